# The DroneRad benchmark protocol: what `drone-rad compare` runs, as data.
#
# Every condition is a set of DroneRad-v7 keywords (the fields of drone_rad_env.DroneRadConfig)
# and a number of episodes. Episode i of a condition is the scene the environment draws from
# seed `first_seed + i`, the same for every policy, so that two policies are compared on the
# same scenes (paired). The seeds are the same in every condition too, and the generator draws a
# scene's uniforms in the same order whatever its ranges, so the conditions share their scenes
# as far as their ranges allow: `obstacles`, `default`, `attenuating`, `weak` and `shielded` fly
# the same starts, sources and obstacle layouts seed for seed, apart in the noise, the strength
# or the attenuation alone; `open_field` the same starts and sources without the obstacles, and
# `cluttered` the same starts and sources in 198 of its 200 scenes. These are common random
# numbers: a difference between two conditions is the conditions', not the scenes' chance, but
# the conditions' figures are not independent samples of the scenes. A condition with
# `scenarios` flies each preset named there instead, `episodes` times each. The time limit is
# the environment's own (300 steps, 30 s) in every condition: no condition may ease itself by
# lengthening it.
#
# Load it with agents.evaluation.load_protocol(); `drone-rad compare --protocol FILE` runs
# another file of this form.

env_id: DroneRad-v7

# Training draws its scenes from seeds below 200000; the benchmark's are far from them.
first_seed: 1000000

# Episodes stepped as one batch in one vector env (a chunk; the unit a Ray task would run).
# The results do not depend on it, only the wall time does.
chunk_size: 64

# The rows of every table. A policy is a built-in name (PD, iLQR, Info, PPO, Oracle) or
# "module:factory", a callable that takes the env and returns an object with predict().
policies: [PD, iLQR, Info, PPO, Oracle]

# The search overhead of a policy is its median time to capture over this policy's, on the
# episodes both capture. The oracle is the iLQR expert told the true source from the first step.
reference: Oracle

# Fly every scene a second time with the belief in the observation replaced by the truth,
# and report each policy's own time to capture when told the source.
told_the_source: true

# The paired bootstrap of time ratios: resamples of the shared episodes, and its seed.
bootstrap:
  resamples: 2000
  seed: 0

# The conditions of the ranking figure (success and overhead per policy, a panel each).
ranking: [default, weak, shielded, cluttered]

conditions:
  paper:
    description: the paper's two set-ups, start (0, 0), source (5, 5), with and without the obstacle at (1, 5); noiseless readings
    scenarios: [paper_open, paper_obstacle]
    env: {noise: none}
    episodes: 1
  open_field:
    description: random scenes without obstacles, noiseless readings
    env: {max_obstacles: 0, noise: none}
    episodes: 100
  obstacles:
    description: random scenes with 0-4 obstacles, noiseless readings
    env: {noise: none}
    episodes: 100
  default:
    description: the DroneRad-v7 defaults, 0-4 obstacles, sources of 5e3-5e4 cps m^2, Poisson counts
    env: {}
    episodes: 200
  attenuating:
    description: the defaults with obstacles that attenuate, mu 0.5-2 /m
    env: {attenuation: true}
    episodes: 100
  weak:
    description: weak sources, 200-1000 cps m^2, as faint as the background a few metres away
    env: {tier: weak}
    episodes: 200
  shielded:
    description: strongly shielding obstacles, mu 3-10 /m (concrete to lead)
    env: {tier: shielded}
    episodes: 200
  cluttered:
    description: 5-8 obstacles, at least 1.2 m apart
    env: {tier: cluttered}
    episodes: 200
