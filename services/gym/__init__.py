"""Point-goal navigation as Gymnasium environments.

Importing this package registers ``lmdpgn/PointNav-v0``::

    import gymnasium
    import services.gym  # registers lmdpgn/PointNav-v0 (or: gymnasium.make("services.gym:lmdpgn/PointNav-v0", ...))

    env = gymnasium.make("lmdpgn/PointNav-v0", workspace="apartment", observation="fpv", backend="inprocess")
    obs, info = env.reset(seed=1)            # episode 0 of `lmdpgn eval --seed 1`
    envs = gymnasium.make_vec("lmdpgn/PointNav-v0", num_envs=16, vectorization_mode="vector_entry_point",
                              workspace="apartment", observation="local_map")   # 16 episodes per simulator call

Spec sheet
----------
- Task: docs/design.md §1. A disk robot (radius 0.18 m) in a 2D workspace with one fixed goal;
  starts are the simulator's seeded random starts (geodesic distance within the workspace's
  ``start_distance``).
- Actions: ``Discrete(13)``, robot frame. 0 is theta_o, a turn to a random collision-free
  heading; k = 1..12 turns by (k-1)*30 degrees counter-clockwise; every action then moves 0.5 m.
  An unsafe action is carried out: the move stops at contact and ``info["collided"]`` is True.
- Observation: a ``Dict``, by ``observation``:
  - ``"fpv"``: ``Box(0, 255, (64, 64, 3), uint8)``, the first-person RGB image (pinhole camera at
    0.9 m, 90 degree field of view, row 0 at the top; side ``fpv_size``);
  - ``"local_map"``: ``Box(0, 255, (51, 51, 3), uint8)``, the egocentric bird's-eye RGB map (robot
    at the centre pixel, heading up, 0.1 m per pixel over a 2.5 m disk, black = unknown; side
    ``local_map_size``);
  - ``"both"``: both;
  - always ``"safe"``: ``MultiBinary(13)`` (int8), the bumper's safe mask over the actions.
  Images are channels last (H, W, 3), as Gymnasium renders and as Stable-Baselines3 transposes.
- Reward (metres): the geodesic progress ``d(x_t) - d(x_{t+1})`` to the goal (the oracle's
  Dijkstra distance on the grid inflated by the robot's radius, docs/design.md §6), so an
  episode's rewards add up to ``d(start) - d(end)``; 0 where either distance is unreachable.
  Optional ``success_bonus`` (added on reaching the goal) and ``collision_penalty`` (subtracted
  on a move that hit something), both 0 by default.
- Termination: ``terminated`` when the robot's centre is within 0.25 m of the goal after a
  step; ``truncated`` after ``step_limit`` steps (50, as ``lmdpgn eval``) without success.
- Info: ``episode_id`` (the simulator's episode id), ``pose`` (x m, y m, psi deg, world frame),
  ``geodesic_distance_m``, ``collided``, ``success`` (and ``is_success``, the Stable-Baselines3
  name), ``steps``, ``path_length_m``.
- Seeding: ``reset(seed=s)`` begins the episodes of seed s, k = 0, 1, 2, ... (one per later
  ``reset()``; sub-environment i of a vector env starts with k = i): episode k < 1024 of seed s
  is ``lmdpgn eval --seed s``'s episode k, the same start and the same theta_o draws
  (services/gym/env.py).
- Backends: ``backend="inprocess"`` runs the simulator's plain modules in this process;
  ``backend="mesh"`` asks a simulator and an oracle service through Zenoh (``session=`` an open
  session, or ``connect=``/``prefix=``, else ``LMDPGN_CONNECT``/``LMDPGN_PREFIX``). Same numbers.
- Vector form: ``PointNavVectorEnv`` steps ``num_envs`` (<= 1024) episodes in one simulator call
  and autoresets in the same step (``info["final_obs"]``, ``info["final_info"]``);
  ``services.gym.sb3.Sb3VecEnv`` hands it to Stable-Baselines3.
- Render: ``render_mode="rgb_array"`` gives the observation's images side by side.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

ENV_ID = "lmdpgn/PointNav-v0"

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="services.gym.env:PointNavEnv",
             vector_entry_point="services.gym.env:PointNavVectorEnv")
