"""Drawing the search with pygame: arena, obstacles, posterior, source, drone and attitude, path, estimate."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from gymnasium.error import DependencyNotInstalled

__all__ = ["Scene", "Renderer", "picture"]

_SKY = (240, 245, 250)
_GROUND = (196, 180, 150)
_OBSTACLE = (120, 124, 132)
_SHIELD = (70, 86, 120)
_SOURCE = (214, 40, 120)
_PATH = (40, 110, 200)
_READING = (20, 60, 140)
_RELIABLE = (30, 160, 80)
_UNRELIABLE = (230, 140, 20)
_DRONE = (30, 30, 30)
_ROTOR = (200, 60, 40)
_TEXT = (20, 20, 20)
_BELIEF = (120, 60, 200)


@dataclass(frozen=True)
class Scene:
    """One frame's content, in world coordinates (metres, y up)."""

    arena: np.ndarray  # (x_min, x_max, ceiling)
    obstacles: np.ndarray  # [K, 4] (x, y, radius, mu); zero radius rows are empty
    source: np.ndarray  # (x, y)
    state: np.ndarray  # [6]
    trajectory: np.ndarray  # [T, 2]
    readings: np.ndarray  # [R, 2] where readings were taken
    estimate: np.ndarray  # (x, y)
    credible_radius: float  # the posterior's 90 % radius about the estimate [m]
    estimate_reliable: bool
    time: float
    reading: float
    belief: np.ndarray | None = None  # [NY, NX] the posterior's cell masses scaled to their peak


def picture(sim, i: int, trajectory: np.ndarray | None = None) -> Scene:
    """What the renderer draws of sub-environment ``i`` of a batch simulation; ``trajectory``
    ``[T, 2]`` is its path so far (its position alone when None)."""
    from drone_rad_env import belief

    report = sim.report[i]
    return Scene(
        arena=sim.arena[i].copy(), obstacles=sim.obstacles[i].copy(), source=sim.scene[i, :2].copy(),
        state=sim.state[i].copy(), trajectory=sim.state[i : i + 1, :2].copy() if trajectory is None else trajectory,
        readings=sim.positions[i, : sim.counts[i]].copy(), estimate=report[belief.EST_X : belief.EST_Y + 1].copy(),
        credible_radius=float(report[belief.RADIUS]), estimate_reliable=bool(report[belief.RELIABLE] > 0.5),
        time=float(sim.steps[i] * sim.config.control_period), reading=float(sim.last_reading[i]),
        belief=sim.belief_image(i),
    )


RENDER_EXTRA_HINT = 'pygame is not installed, run `pip install "drone-rad[render]"`'
"""What to do when rendering needs pygame and it is missing."""


def require_pygame():
    """The ``pygame`` module, or Gymnasium's ``DependencyNotInstalled`` saying how to install it
    (the ``[render]`` extra); callers that render later check it before their work starts."""
    try:
        import pygame
    except ImportError as e:
        raise DependencyNotInstalled(RENDER_EXTRA_HINT) from e
    return pygame


class Renderer:
    """Draws :class:`Scene` frames headless (``"rgb_array"``) or in a window (``"human"``).

    pygame has one display per process, which every ``"human"`` renderer shares: closing one
    quits the display only when it is the last one open (:attr:`_windows` counts them), so that
    closing one env leaves another's window drawing."""

    _windows = 0
    """The ``"human"`` renderers open in this process."""

    def __init__(self, mode: str, fps: int = 10, width: int = 640, height: int = 480):
        pygame = require_pygame()
        if mode not in ("rgb_array", "human"):
            raise ValueError(f"render mode must be 'rgb_array' or 'human', got {mode!r}")
        self.mode, self.fps, self.size = mode, fps, (width, height)
        self._pygame = pygame
        pygame.font.init()
        self._font = pygame.font.Font(None, 20)
        if mode == "human":
            pygame.display.init()
            self._screen = pygame.display.set_mode(self.size)
            pygame.display.set_caption("DroneRad")
            Renderer._windows += 1
        else:  # an off-screen surface: no window, no display needed
            self._screen = pygame.Surface(self.size)
        self._clock = pygame.time.Clock()
        self._closed = False

    def draw(self, scene: Scene) -> np.ndarray | None:
        pg = self._pygame
        if self._closed:
            raise RuntimeError("the renderer is closed")
        width, height = self.size
        x_min, x_max, ceiling = (float(v) for v in scene.arena)
        margin = 20
        scale = min((width - 2 * margin) / (x_max - x_min), (height - 2 * margin - 24) / ceiling)
        left = (width - scale * (x_max - x_min)) / 2
        bottom = height - margin

        def to_px(x, y):
            return (int(round(left + (x - x_min) * scale)), int(round(bottom - y * scale)))

        surface = pg.Surface(self.size)
        surface.fill(_SKY)
        pg.draw.rect(surface, _GROUND, pg.Rect(0, bottom, width, height - bottom))
        top_left = to_px(x_min, ceiling)
        pg.draw.rect(surface, (160, 160, 170), pg.Rect(*top_left, int(scale * (x_max - x_min)), int(scale * ceiling)), 1)
        if scene.belief is not None:
            self._draw_belief(surface, scene, to_px, scale)
        for x, y, r, mu in scene.obstacles:
            if r <= 0:
                continue
            color = _SHIELD if mu > 0 else _OBSTACLE
            pg.draw.circle(surface, color, to_px(x, y), max(2, int(r * scale)))
        if len(scene.readings):
            for x, y in scene.readings:
                pg.draw.circle(surface, _READING, to_px(x, y), 3)
        if len(scene.trajectory) > 1:
            pg.draw.lines(surface, _PATH, False, [to_px(x, y) for x, y in scene.trajectory], 2)
        self._draw_source(surface, to_px(*scene.source), scale)
        color = _RELIABLE if scene.estimate_reliable else _UNRELIABLE
        cx, cy = to_px(*scene.estimate)
        pg.draw.line(surface, color, (cx - 7, cy - 7), (cx + 7, cy + 7), 3)
        pg.draw.line(surface, color, (cx - 7, cy + 7), (cx + 7, cy - 7), 3)
        radius = int(min(scene.credible_radius, 20.0) * scale)
        if radius > 3:
            pg.draw.circle(surface, color, (cx, cy), radius, 1)
        self._draw_drone(surface, scene.state, to_px, scale)
        status = f"t = {scene.time:5.1f} s   reading = {scene.reading:9.1f} cps   90 % radius {scene.credible_radius:5.2f} m"
        surface.blit(self._font.render(status, True, _TEXT), (margin, 6))
        self._screen.blit(surface, (0, 0))
        if self.mode == "human":
            pg.event.pump()
            self._clock.tick(self.fps)
            pg.display.flip()
            return None
        return np.transpose(np.array(pg.surfarray.pixels3d(self._screen)), axes=(1, 0, 2)).copy()

    def _draw_belief(self, surface, scene: Scene, to_px, scale) -> None:
        """The posterior as shaded cells, darker where it holds more mass."""
        pg = self._pygame
        ny, nx = scene.belief.shape
        x_min, x_max, ceiling = (float(v) for v in scene.arena)
        hx, hy = (x_max - x_min) / nx, ceiling / ny
        width, height = max(1, int(math.ceil(hx * scale))), max(1, int(math.ceil(hy * scale)))
        for iy in range(ny):
            for ix in range(nx):
                level = float(scene.belief[iy, ix])
                if level < 0.02:
                    continue
                shade = tuple(int(round(sky + (b - sky) * min(1.0, 0.15 + 0.85 * level))) for sky, b in zip(_SKY, _BELIEF))
                left, top = to_px(x_min + ix * hx, (iy + 1) * hy)
                pg.draw.rect(surface, shade, pg.Rect(left, top, width, height))

    def _draw_source(self, surface, center, scale) -> None:
        pg = self._pygame
        radius = max(6, int(0.25 * scale))
        pg.draw.circle(surface, (255, 220, 40), center, radius)
        for k in range(3):  # the trefoil of the radiation symbol
            a = math.radians(90 + 120 * k)
            points = [center]
            for da in (-30, 30):
                points.append((center[0] + radius * math.cos(a + math.radians(da)), center[1] - radius * math.sin(a + math.radians(da))))
            pg.draw.polygon(surface, _SOURCE, points)
        pg.draw.circle(surface, (255, 220, 40), center, max(2, radius // 4))

    def _draw_drone(self, surface, state, to_px, scale) -> None:
        pg = self._pygame
        x, y, theta = float(state[0]), float(state[1]), float(state[2])
        half = 0.35  # drawn half-span [m], larger than life so that the attitude reads at a glance
        axis = np.array([math.cos(theta), math.sin(theta)])
        up = np.array([-math.sin(theta), math.cos(theta)])  # thrust direction
        ends = [np.array([x, y]) + s * half * axis for s in (-1.0, 1.0)]
        pg.draw.line(surface, _DRONE, to_px(*ends[0]), to_px(*ends[1]), 4)
        for end in ends:
            hub = end + 0.08 * up
            pg.draw.line(surface, _DRONE, to_px(*end), to_px(*hub), 2)
            rotor = [to_px(*(hub - 0.14 * axis)), to_px(*(hub + 0.14 * axis))]
            pg.draw.line(surface, _ROTOR, rotor[0], rotor[1], 3)
        pg.draw.circle(surface, _DRONE, to_px(x, y), 4)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self.mode == "human":
                Renderer._windows -= 1
                if Renderer._windows == 0:  # (the display is the process's: quit with the last window alone)
                    self._pygame.display.quit()
