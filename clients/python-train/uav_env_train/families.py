"""Policy families (``uav-env-train --policy``): which network a run trains, by name.

- ``mlp`` (the default): SB3's `MlpPolicy`, fully connected layers (``net_arch``) over the
  whole observation.
- ``conv1d``: Long et al.'s encoder over the last K LiDAR scans (`uav_env_train.conv1d`), then
  the ``net_arch`` heads; with SB3 and with TorchRL (`torchrl_nets.Encoded`, IPPO and MAPPO).
  The observation must hold K ≥ 2 frames (``--frames K`` or ``observation.history`` in the
  scenario); Long et al. use 3.
- ``lstm``: sb3-contrib's `RecurrentPPO` with `MlpLstmPolicy`: an LSTM of ``lstm_hidden``
  cells (``lstm_layers`` deep) between the observation and the ``net_arch`` heads, one for the
  actor and one for the critic. Each UAV slot carries its own state, reset at that UAV's own
  episode start (RESPAWN: a slot's done flag, a respawn in the middle of its arena's episode
  included), in training and in evaluation.

Sizes are hyperparameters (``--hparams``): ``conv_filters``, ``conv_kernels``, ``conv_strides``,
``conv_fc`` for conv1d; ``lstm_hidden``, ``lstm_layers`` for lstm. A family is recorded in the
run's ``train_config.json``; a saved model knows its own (SB3 pickles the policy's class), so
evaluation and export need no flag.

GRU has no maintained SB3 implementation (sb3-contrib ships LSTM only), so it is not offered;
the recurrent family trains with SB3 only (TorchRL's `LSTMModule` needs its own rollout and
loss wiring, not written yet).
"""

from __future__ import annotations

from typing import Any

#: The families `uav-env-train --policy` takes.
FAMILIES = ("mlp", "conv1d", "lstm")
#: Frames the conv1d family needs at least (the scans' channels).
MIN_CONV_FRAMES = 2


def check_family(policy: str, *, framework: str, independent: bool, history: int) -> None:
    """Refuses a family that cannot train in this set-up, naming the flag (ValueError)."""
    if policy not in FAMILIES:
        raise ValueError(f"--policy {policy!r} is not one of {', '.join(FAMILIES)}")
    if is_recurrent(policy) and framework != "sb3":
        raise ValueError(
            f"--policy {policy} trains with --framework sb3; the torchrl trainer has mlp and conv1d"
        )
    if is_recurrent(policy) and independent:
        raise ValueError(
            f"--policy {policy}: --independent learners train the feed-forward families "
            "(mlp, conv1d)"
        )
    if policy == "conv1d" and history < MIN_CONV_FRAMES:
        raise ValueError(
            f"--policy conv1d convolves the last K LiDAR scans, but the observation holds "
            f"{history} frame: give --frames K (K >= {MIN_CONV_FRAMES}; Long et al. use 3) or "
            "observation.history in the scenario"
        )


def is_recurrent(policy: str) -> bool:
    """Whether the family carries a state from step to step."""
    return policy == "lstm"


def sb3_algorithm(policy: str):
    """(algorithm class, policy name) SB3 trains the family with."""
    if is_recurrent(policy):
        from sb3_contrib import RecurrentPPO

        return RecurrentPPO, "MlpLstmPolicy"
    from stable_baselines3 import PPO

    return PPO, "MlpPolicy"


def sb3_policy_kwargs(policy: str, h: dict[str, Any], layout) -> dict[str, Any]:
    """The family's additions to SB3's ``policy_kwargs`` for a spec's observation `layout`."""
    if policy == "conv1d":
        from .conv1d import split_layout
        from .sb3_features import LidarFeatures

        scans, rest = split_layout(layout)
        return {
            "features_extractor_class": LidarFeatures,
            "features_extractor_kwargs": {
                "scans": scans,
                "rest": rest,
                "filters": list(h["conv_filters"]),
                "kernels": list(h["conv_kernels"]),
                "strides": list(h["conv_strides"]),
                "fc": int(h["conv_fc"]),
            },
        }
    if policy == "lstm":
        return {
            "lstm_hidden_size": int(h["lstm_hidden"]),
            "n_lstm_layers": int(h["lstm_layers"]),
            "shared_lstm": False,
            "enable_critic_lstm": True,
        }
    return {}


def saved_algorithm(model_path) -> type:
    """The SB3 algorithm class that saved `model_path` (PPO or RecurrentPPO), read from the
    policy class recorded in the zip, so a model loads without knowing its family."""
    import json
    import zipfile

    with zipfile.ZipFile(model_path) as z:
        data = json.loads(z.read("data"))
    module = (data.get("policy_class") or {}).get("__module__", "")
    if module.startswith("sb3_contrib.common.recurrent"):
        from sb3_contrib import RecurrentPPO

        return RecurrentPPO
    from stable_baselines3 import PPO

    return PPO


__all__ = [
    "FAMILIES",
    "check_family",
    "is_recurrent",
    "saved_algorithm",
    "sb3_algorithm",
    "sb3_policy_kwargs",
]
