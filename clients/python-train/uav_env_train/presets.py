"""Training presets: the paper's PPO set-ups, our tuned one, and a smoke-sized one.

A preset is a scenario patch, a number of arenas, a step budget and one flat dict of
hyperparameters; ``--hparams '{"learning_rate": 1e-4}'`` overrides any of them. Step budgets and
``n_steps`` count *agent* steps: one environment step of A arenas of U UAVs is A·U agent steps,
the unit SB3's ``total_timesteps`` counts in over `uav_env.sb3.UavVecEnv` (one slot per UAV).

Hyperparameters (SB3 PPO's names; TorchRL reads the same keys):

- n_steps: rollout length per UAV slot; batch_size: minibatch size in agent steps;
- learning_rate, lr_schedule ("constant" or "linear" decay to 0), n_epochs, gamma, gae_lambda,
  clip_range, ent_coef, vf_coef, max_grad_norm, target_kl (None: off);
- net_arch (hidden sizes of the policy and of the value network), activation ("tanh", "relu"),
  log_std_init;
- the policy families' sizes (`uav_env_train.families`; other families ignore them):
  conv_filters, conv_kernels, conv_strides, conv_fc (conv1d: Long et al.'s 32/32 filters,
  kernels 5/3, strides 2/2, a 256-unit layer), lstm_hidden, lstm_layers (lstm: 128 cells, 1);
- normalize_obs, normalize_reward: SB3 `VecNormalize` (running mean/std; saved with the model);
- sync_arenas: restart an arena (new obstacles, all its UAVs together) once each of its UAVs
  has finished an episode, as evaluation episodes run (`uav_env.restarts.ArenaRestarts`: SB3's
  `SyncedArenas` wrapper, TorchRL's ``UavTorchRLEnv(sync_arenas=True)``); False leaves the
  arenas in plain RESPAWN mode, never reset.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

#: PPO as the paper's section V-C trains it (SB3's defaults where the paper says nothing).
PAPER_HPARAMS: dict[str, Any] = {
    "n_steps": 2048,
    "batch_size": 32,
    "learning_rate": 1e-5,
    "lr_schedule": "constant",
    "n_epochs": 10,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "ent_coef": 0.0,
    "vf_coef": 0.5,
    "max_grad_norm": 0.5,
    "target_kl": None,
    "net_arch": [64, 64],
    "activation": "tanh",
    "log_std_init": 0.0,
    "normalize_obs": False,
    "normalize_reward": False,
    "sync_arenas": True,
    "conv_filters": [32, 32],
    "conv_kernels": [5, 3],
    "conv_strides": [2, 2],
    "conv_fc": 256,
    "lstm_hidden": 128,
    "lstm_layers": 1,
}


@dataclass(frozen=True)
class TrainPreset:
    """One training set-up."""

    name: str
    description: str
    timesteps: int
    """Agent steps to train for."""
    arenas: int
    """Arenas stepped together (each holds the scenario's U UAVs, so A·U slots)."""
    hparams: dict[str, Any]
    scenario_overrides: dict[str, Any] = field(default_factory=dict)
    """Patch merged onto the scenario (e.g. the reward preset)."""
    scenario: str | None = None
    """The scenario trained on when ``--scenario`` is not given (None: paper-crossing)."""
    policy: str = "mlp"
    """The policy family trained when ``--policy`` is not given (`uav_env_train.families`)."""

    def resolved_hparams(self, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
        """The hyperparameters with `overrides` applied; unknown keys are errors."""
        out = copy.deepcopy(self.hparams)
        for key, value in (overrides or {}).items():
            if key not in PAPER_HPARAMS:
                raise ValueError(f"unknown hyperparameter {key!r}; known: {sorted(PAPER_HPARAMS)}")
            out[key] = value
        return out


#: The shaped reward as `fast` and `quick` train on it. Over the shaped preset's defaults, a
#: collision costs 50 (not 10) and every step 0.05 (not 0.01): with the progress term paying
#: ~5 per metre, a UAV that crashed near its target had kept most of an episode's reward, and
#: one that hovered lost almost nothing. On paper-crossing both changes together scored better
#: than the defaults and than either alone (BENCHMARKS.md, "Training", the reward tuning table).
FAST_REWARD: dict[str, Any] = {
    "reward": {"preset": "shaped", "collision_penalty": 50.0, "time_penalty": 0.05}
}


def _with(**changes: Any) -> dict[str, Any]:
    return {**PAPER_HPARAMS, **changes}


#: `fast`'s PPO (also `explore`'s).
FAST_HPARAMS: dict[str, Any] = _with(
    n_steps=128,
    batch_size=2048,
    learning_rate=3e-4,
    lr_schedule="linear",
    n_epochs=10,
    gamma=0.99,
    gae_lambda=0.95,
    net_arch=[256, 256],
    activation="tanh",
    normalize_obs=True,
    normalize_reward=True,
)


PRESETS: dict[str, TrainPreset] = {
    p.name: p
    for p in (
        TrainPreset(
            name="paper",
            description="Section V-C: n_steps 2048, batch 32, lr 1e-5, gamma 0.99, 10 epochs, "
            "1M timesteps, the paper's reward.",
            timesteps=1_000_000,
            arenas=1,
            hparams=_with(),
            scenario_overrides={"reward": {"preset": "paper"}},
        ),
        TrainPreset(
            name="paper-algorithm",
            description="Section IV-B's variant: the same with 64-step rollouts.",
            timesteps=1_000_000,
            arenas=1,
            hparams=_with(n_steps=64),
            scenario_overrides={"reward": {"preset": "paper"}},
        ),
        TrainPreset(
            name="fast",
            description="Ours: the shaped reward with a -50 collision penalty and a -0.05 "
            "step cost, 32 arenas (128 UAV slots), large batches, lr 3e-4 decaying, "
            "observation and reward normalization, 1M agent steps.",
            timesteps=1_000_000,
            arenas=32,
            hparams=FAST_HPARAMS,
            scenario_overrides=FAST_REWARD,
        ),
        TrainPreset(
            name="fast-conv1d",
            description="`fast`'s PPO and reward with the conv1d family (Long et al.'s Conv1D "
            "over the last 3 LiDAR scans) on half the budget, 500k agent steps: on "
            "paper-crossing it beats `fast` in about the same wall time (BENCHMARKS.md, "
            '"Policy families").',
            timesteps=500_000,
            arenas=32,
            hparams=FAST_HPARAMS,
            scenario_overrides={**FAST_REWARD, "observation": {"history": 3}},
            policy="conv1d",
        ),
        TrainPreset(
            name="explore",
            description="The coverage task (`explore-4` unless --scenario names another): "
            "`fast`'s PPO, keeping the scenario's own reward (the coverage terms; `fast`'s "
            "reward patch would drop them), arenas in RESPAWN mode (a mission's end restarts "
            "its arena), 2M agent steps.",
            timesteps=2_000_000,
            arenas=32,
            hparams={**FAST_HPARAMS, "sync_arenas": False},
            scenario="explore-4",
        ),
        TrainPreset(
            name="quick",
            description="Smoke-sized: `fast`'s reward on a 150k-step budget, for trying the "
            "commands and for tests. It learns nothing useful on paper-crossing (`fast` "
            "still succeeds in no episode well past this budget).",
            timesteps=150_000,
            arenas=16,
            hparams=_with(
                n_steps=128,
                batch_size=1024,
                learning_rate=5e-4,
                lr_schedule="linear",
                n_epochs=10,
                net_arch=[128, 128],
                activation="tanh",
                normalize_obs=True,
                normalize_reward=True,
            ),
            scenario_overrides=FAST_REWARD,
        ),
    )
}


def get_preset(name: str) -> TrainPreset:
    """The preset called `name`; ValueError listing the known ones otherwise."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown training preset {name!r}; known: {sorted(PRESETS)}") from None


def activation_class(name: str) -> type:
    """The torch.nn module class of hyperparameter ``activation``, for both frameworks."""
    from torch import nn

    classes = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}
    if name not in classes:
        raise ValueError(f"hparams.activation: {name!r} is not one of {', '.join(classes)}")
    return classes[name]
