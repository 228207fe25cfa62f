"""Training and evaluation of decentralized policies over uav-env: the package's main job.

Console scripts (see `cli`):

- ``uav-env-train``: PPO with one policy shared by every UAV, each acting on its own observation
  only. Stable-Baselines3 over `uav_env.sb3.UavVecEnv` (one VecEnv slot per UAV) by default;
  ``--framework torchrl`` trains IPPO, or MAPPO with ``--mappo`` (a critic over the arena's
  UAVs' observations, or with ``--critic state`` over the server's global state of the
  arena), with TorchRL's `ClipPPOLoss`, GAE and a collector over
  `uav_env.torchrl.UavTorchRLEnv`.
- ``uav-env-eval``: evaluates a saved policy next to the baselines (straight to goal, an
  artificial potential field, ORCA) on the same seeded episodes, prints a table with 95%
  confidence intervals, draws trajectories, an animation and a LiDAR-robustness sweep.

Modules: `scenario` (what ``--scenario`` means), `presets` (hyperparameters), `sb3_train`,
`torchrl_train`, `callbacks` (TensorBoard metrics), `episodes` (fixed-seed evaluation episodes),
`eval_stats` (statistics with 95% intervals, the table), `evaluation` (`uav-env-eval`),
`baselines` (straight, potential field), `orca` (ORCA by RVO2, `pyrvo`), `plots`, `cli`.
"""
