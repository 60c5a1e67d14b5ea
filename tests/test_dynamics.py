import math

import numpy as np
import pytest

from drone_rad_env import PlanarQuadrotor, QuadrotorParams


@pytest.fixture
def quad():
    return PlanarQuadrotor()


def numeric_jacobians(f, state, control, eps=1e-6):
    a = np.stack([(f(state + eps * e, control) - f(state - eps * e, control)) / (2 * eps) for e in np.eye(6)], axis=-1)
    b = np.stack([(f(state, control + eps * e) - f(state, control - eps * e)) / (2 * eps) for e in np.eye(2)], axis=-1)
    return a, b


def test_hover_holds_exactly(quad):
    state = np.array([1.0, 2.0, 0.0, 0.0, 0.0, 0.0])
    for _ in range(100):
        state = quad.step(state, quad.hover_control, dt=0.1, substeps=2)
    np.testing.assert_array_equal(state, [1.0, 2.0, 0.0, 0.0, 0.0, 0.0])


def test_free_fall_matches_closed_form(quad):
    g = quad.params.gravity
    state = np.array([0.0, 50.0, 0.3, 1.0, 0.0, 0.0])  # tilted, moving sideways, no thrust
    t = 0.0
    for _ in range(30):
        state = quad.step(state, np.zeros(2), dt=0.1)
        t += 0.1
    np.testing.assert_allclose(state[1], 50.0 - 0.5 * g * t**2, rtol=0, atol=1e-10)
    np.testing.assert_allclose(state[4], -g * t, atol=1e-10)
    np.testing.assert_allclose(state[0], t, atol=1e-10)  # xdot = 1 unchanged, x = t


def test_constant_tilt_gives_textbook_acceleration(quad):
    m, g = quad.params.mass, quad.params.gravity
    theta, thrust = 0.2, 1.3 * m * g
    state = np.array([0.0, 5.0, theta, 0.0, 0.0, 0.0])
    t = 1.5
    out = quad.step(state, np.array([thrust, 0.0]), dt=t, substeps=3)
    ax, ay = -thrust * np.sin(theta) / m, thrust * np.cos(theta) / m - g
    np.testing.assert_allclose(out[:2], [0.5 * ax * t**2, 5.0 + 0.5 * ay * t**2], atol=1e-9)
    np.testing.assert_allclose(out[3:5], [ax * t, ay * t], atol=1e-9)
    assert out[2] == theta and out[5] == 0.0


def test_moment_sign_follows_eq4(quad):
    d = quad.derivative(np.zeros(6), np.array([quad.params.hover_thrust, 0.01]))
    assert d[5] == pytest.approx(-0.01 / quad.params.inertia)  # J thetadd = -M


def test_continuous_jacobians_match_finite_differences(quad):
    rng = np.random.default_rng(0)
    state = rng.normal(size=(4, 6))
    control = np.abs(rng.normal(size=(4, 2))) * [5.0, 0.02]
    a, b = quad.jacobians(state, control)
    a_num, b_num = numeric_jacobians(quad.derivative, state, control)
    np.testing.assert_allclose(a, a_num, atol=1e-7)
    np.testing.assert_allclose(b, b_num, atol=1e-7)


@pytest.mark.parametrize("substeps", [1, 3])
def test_discrete_jacobians_match_finite_differences(quad, substeps):
    rng = np.random.default_rng(1)
    state = rng.normal(size=(5, 6))
    control = np.abs(rng.normal(size=(5, 2))) * [5.0, 0.02]
    step = lambda s, u: quad.step(s, u, 0.2, substeps)  # noqa: E731
    next_state, a, b = quad.step_jacobians(state, control, 0.2, substeps)
    np.testing.assert_array_equal(next_state, step(state, control))
    a_num, b_num = numeric_jacobians(step, state, control)
    np.testing.assert_allclose(a, a_num, atol=1e-7)
    np.testing.assert_allclose(b, b_num, atol=1e-7)


def test_batched_equals_single(quad):
    rng = np.random.default_rng(2)
    state, control = rng.normal(size=(3, 7, 6)), rng.normal(size=(3, 7, 2))
    batched = quad.step(state, control, 0.1, 2)
    assert batched.shape == (3, 7, 6)
    np.testing.assert_array_equal(batched[1, 4], quad.step(state[1, 4], control[1, 4], 0.1, 2))


def test_rk4_converges_at_fourth_order(quad):
    state, control = np.array([0.0, 5.0, 0.1, 1.0, 0.5, 2.0]), np.array([6.0, 0.01])
    reference = quad.step(state, control, 1.0, 256)
    errors = [np.abs(quad.step(state, control, 1.0, n) - reference).max() for n in (8, 16)]
    assert 12 < errors[0] / errors[1] < 20  # 2^4 = 16


@pytest.mark.parametrize(
    "kwargs, name",
    [({"mass": -1.0}, "mass"), ({"inertia": 0.0}, "inertia"), ({"gravity": float("nan")}, "gravity"),
     ({"max_thrust": 1.0}, "max_thrust"), ({"max_moment": float("inf")}, "max_moment")],
)
def test_bad_parameters_are_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        QuadrotorParams(**kwargs)


def test_bad_step_arguments(quad):
    with pytest.raises(ValueError, match="dt"):
        quad.step(np.zeros(6), quad.hover_control, dt=0.0)
    with pytest.raises(ValueError, match="substeps"):
        quad.step(np.zeros(6), quad.hover_control, dt=0.1, substeps=0)
    with pytest.raises(ValueError, match="shape"):
        quad.step(np.zeros(4), quad.hover_control, dt=0.1)


@pytest.mark.parametrize("method", ["derivative", "jacobians", "step", "step_jacobians"])
def test_non_finite_or_non_numeric_states_and_controls_are_named(quad, method):
    call = getattr(quad, method)
    extra = {"dt": 0.1} if method.startswith("step") else {}
    bad_state = np.array([0.0, 1.0, math.nan, 0.0, 0.0, 0.0])
    for state, control, match in [
        (bad_state, quad.hover_control, "state must be finite"),
        (np.zeros((2, 6)), np.array([[math.inf, 0.0], [1.0, 0.0]]), "control must be finite"),
        (np.zeros(6), np.array([True, False]), "control must be real numbers, not booleans"),
        ("abcdef", quad.hover_control, "state must be real numbers"),
        (np.zeros((3, 6)), np.zeros((2, 2)), "state .* and control .* must have batch shapes that broadcast"),
    ]:
        with pytest.raises(ValueError, match=match):
            call(state, control, **extra)


def test_limits_and_clipping(quad):
    p = quad.params
    np.testing.assert_array_equal(p.control_low, [0.0, -p.max_moment])
    np.testing.assert_array_equal(p.control_high, [p.max_thrust, p.max_moment])
    np.testing.assert_array_equal(quad.clip_control(np.array([[-1.0, 1.0], [50.0, -1.0], [3.0, 0.01]])),
                                  [[0.0, p.max_moment], [p.max_thrust, -p.max_moment], [3.0, 0.01]])
    np.testing.assert_array_equal(p.as_array(), [p.mass, p.inertia, p.gravity, p.max_thrust, p.max_moment])
    assert quad.hover_control[0] == pytest.approx(p.mass * p.gravity)


def test_the_kernel_steps_in_place():
    from drone_rad_env.dynamics import rk4_step

    p = QuadrotorParams().as_array()
    state = np.array([0.0, 5.0, 0.1, 1.0, 0.5, 2.0])
    out = np.empty(6)
    rk4_step(state, 6.0, 0.01, 0.1, 2, p, out)
    rk4_step(state, 6.0, 0.01, 0.1, 2, p, state)  # out may be the state itself
    np.testing.assert_array_equal(state, out)


@pytest.mark.parametrize("kwargs", [{"mass": True}, {"inertia": "small"}, {"gravity": None}])
def test_parameters_must_be_numbers(kwargs):
    with pytest.raises(ValueError, match=f"QuadrotorParams.{next(iter(kwargs))} must be a number"):
        QuadrotorParams(**kwargs)


def test_numpy_parameters_are_accepted_and_a_bad_params_object_refused():
    assert QuadrotorParams(mass=np.float32(0.5)).mass == 0.5
    with pytest.raises(ValueError, match="params must be a QuadrotorParams"):
        PlanarQuadrotor({"mass": 1.0})
    with pytest.raises(ValueError, match="dt"):
        PlanarQuadrotor().step(np.zeros(6), np.zeros(2), dt=True)
