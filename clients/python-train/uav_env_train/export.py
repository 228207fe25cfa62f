"""``uav-env-export``: a trained policy as an ONNX model, for onnxruntime, tract or any runtime.

The model is the run's deterministic actor with its observation normalization folded in:

- input ``obs``: float32 ``[N, obs_dim]``, one row per UAV (any N: every UAV of every arena);
- output ``action``: float32 ``[N, act_dim]``, the action the evaluation takes (SB3: the mean
  clipped to the action bounds; TorchRL: tanh of the mean), within ``[action_low, action_high]``.

A recurrent policy (the lstm family) carries its state explicitly: inputs ``state_h`` and
``state_c``, float32 ``[layers, N, hidden]`` (zeros on a UAV's first step of an episode: the
caller zeroes a UAV's column when its episode starts), and outputs ``state_h_out`` and
``state_c_out`` of the same shape, the state to feed back on the UAV's next step. Metadata
``uav_env.state`` is then ``lstm`` and ``uav_env.state_shape`` ``layers,hidden``; a policy
without a state has neither.

Metadata properties (``uav_env.*``, read by `uav_env_client::Policy` in Rust and by
`OnnxController`): ``format`` (``"1"``), ``obs_dim``, ``act_dim``, ``obs_layout`` (the spec's layout
as `layout_signature` writes it), ``action_low``/``action_high`` (comma-separated), ``scenario``
(the preset trained on) and ``source`` (``sb3``, ``torchrl`` or ``independent[k]``). A runtime
refuses an environment whose layout or action bounds differ.

Every kind of run the trainers write is accepted: an SB3 run (``final_model.zip`` with its
VecNormalize statistics, or a checkpoint), a TorchRL run (``final_model.pt`` or a checkpoint), and
an independent run (``independent.json``: one model per UAV slot, written as ``OUT`` with
``_uav<k>`` before the suffix). The environment's spec is read from a session on the run's saved
scenario (``scenario.json``), on ``--server`` or on a local server.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from uav_env.spaces import layout_signature

from .run import HelpFormatter, model_file
from .scenario import SCENARIO_FILE, Scenario, load_resolved

METADATA_FORMAT = "1"
INPUT = "obs"
OUTPUT = "action"
#: A recurrent policy's state inputs and outputs, in order.
STATE_INPUTS = ("state_h", "state_c")
STATE_OUTPUTS = ("state_h_out", "state_c_out")


def _torch():
    import torch

    return torch


def sb3_actor(model_path: Path):
    """The deterministic actor of an SB3 model as a torch module: VecNormalize's observation
    normalization (when the run had one), the policy's mean action, clipped to the bounds."""
    torch = _torch()
    from .sb3_train import load_policy

    model, stats = load_policy(model_path)
    policy = model.policy.to("cpu").eval()
    low = torch.as_tensor(model.action_space.low, dtype=torch.float32)
    high = torch.as_tensor(model.action_space.high, dtype=torch.float32)
    norm = None
    if stats is not None and stats.norm_obs:
        rms = stats.obs_rms
        norm = (
            torch.as_tensor(rms.mean, dtype=torch.float32),
            torch.as_tensor(np.sqrt(rms.var + stats.epsilon), dtype=torch.float32),
            float(stats.clip_obs),
        )

    class Sb3Actor(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.policy = policy
            self.register_buffer("low", low)
            self.register_buffer("high", high)
            if norm is not None:
                self.register_buffer("mean", norm[0])
                self.register_buffer("std", norm[1])
            self.clip_obs = norm[2] if norm is not None else None

        def normalized(self, obs):
            if self.clip_obs is None:
                return obs
            return torch.clamp((obs - self.mean) / self.std, -self.clip_obs, self.clip_obs)

        def head(self, latent):
            latent = self.policy.mlp_extractor.forward_actor(latent)
            return torch.clamp(self.policy.action_net(latent), self.low, self.high)

        def forward(self, obs):
            obs = self.normalized(obs)
            return self.head(self.policy.extract_features(obs, self.policy.pi_features_extractor))

    if not hasattr(policy, "lstm_actor"):
        return Sb3Actor().eval()

    class Sb3RecurrentActor(Sb3Actor):
        """One step of the actor's LSTM on each row, its state in and out (sb3-contrib's
        `_process_sequence` for a sequence of length 1, the episode-start reset left to the
        caller, who zeroes the state)."""

        state = ("lstm", policy.lstm_actor.num_layers, policy.lstm_actor.hidden_size)

        def forward(self, obs, state_h, state_c):
            obs = self.normalized(obs)
            features = self.policy.extract_features(obs, self.policy.pi_features_extractor)
            out, (h, c) = self.policy.lstm_actor(features.unsqueeze(0), (state_h, state_c))
            return self.head(out.squeeze(0)), h, c

    return Sb3RecurrentActor().eval()


def torchrl_actor(path: Path):
    """The deterministic actor of a TorchRL run as a torch module over one row per UAV: the
    shared, decentralized `MultiAgentMLP` of the actor is one MLP applied to each UAV's own
    observation, so it is rebuilt as that MLP (same weights), after the run's observation
    normalization (and the conv1d family's encoder), with the actor's tanh."""
    torch = _torch()
    from torchrl.modules import MLP

    from .presets import activation_class
    from .torchrl_nets import load_actor

    actor, meta = load_actor(path)
    h = meta["hparams"]
    net = actor.net.net  # the mean's network: a MultiAgentMLP, or an Encoded one (conv1d)
    encoder = getattr(net, "encoder", None)
    heads = net.head if encoder is not None else net
    mlp = MLP(
        in_features=encoder.out_dim if encoder is not None else meta["obs_dim"],
        out_features=meta["act_dim"],
        depth=len(h["net_arch"]),
        num_cells=list(h["net_arch"]),
        activation_class=activation_class(h["activation"]),
    )
    shared = heads.state_dict()
    mlp.load_state_dict({k.removeprefix("params."): v for k, v in shared.items()})
    norm = None
    if actor.normalizer is not None:
        stats = actor.normalizer.stats
        norm = (
            torch.as_tensor(stats.mean, dtype=torch.float32),
            torch.as_tensor(np.sqrt(stats.var + 1e-8), dtype=torch.float32),
            float(actor.normalizer.clip),
        )

    class TorchRLActor(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.encoder = encoder
            self.mlp = mlp
            if norm is not None:
                self.register_buffer("mean", norm[0])
                self.register_buffer("std", norm[1])
            self.clip_obs = norm[2] if norm is not None else None

        def forward(self, obs):
            if self.clip_obs is not None:
                obs = torch.clamp((obs - self.mean) / self.std, -self.clip_obs, self.clip_obs)
            if self.encoder is not None:
                obs = self.encoder(obs)
            return torch.tanh(self.mlp(obs))

    return TorchRLActor().eval()


def export_module(module: Any, spec: Any, out: Path, *, scenario: str, source: str) -> Path:
    """Writes `module` (``[N, obs_dim]`` → ``[N, act_dim]``; with a ``state`` attribute, the
    state in and out too) to `out` with the metadata of `spec` (an `EnvSpec`), checked with
    ``onnx.checker``."""
    torch = _torch()
    import onnx

    rows = torch.export.Dim("N")
    example = (torch.zeros(2, spec.obs_dim, dtype=torch.float32),)
    inputs, outputs, dynamic = [INPUT], [OUTPUT], [{0: rows}]
    state = getattr(module, "state", None)
    if state is not None:  # ("lstm", layers, hidden)
        _, layers, hidden = state
        example += tuple(torch.zeros(layers, 2, hidden) for _ in STATE_INPUTS)
        inputs += STATE_INPUTS
        outputs += STATE_OUTPUTS
        dynamic += [{1: rows} for _ in STATE_INPUTS]
    out.parent.mkdir(parents=True, exist_ok=True)
    program = torch.onnx.export(
        module,
        example,
        input_names=inputs,
        output_names=outputs,
        dynamic_shapes=tuple(dynamic),
        dynamo=True,
        verbose=False,
    )
    model = program.model_proto
    metadata = {
        "format": METADATA_FORMAT,
        "obs_dim": str(spec.obs_dim),
        "act_dim": str(spec.act_dim),
        "obs_layout": layout_signature(spec),
        "action_low": ",".join(repr(float(v)) for v in spec.action_low),
        "action_high": ",".join(repr(float(v)) for v in spec.action_high),
        "scenario": scenario,
        "source": source,
    }
    if state is not None:
        metadata["state"] = state[0]
        metadata["state_shape"] = f"{state[1]},{state[2]}"
    onnx.helper.set_model_props(model, {f"uav_env.{k}": v for k, v in metadata.items()})
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, str(out))
    return out


def check_metadata(metadata: dict[str, str], spec: Any, *, source: str) -> None:
    """Raises ValueError, naming what differs, when `spec` (an `EnvSpec`) is not the environment
    the exported policy's `metadata` (its ``uav_env.*`` properties) was written for."""

    def get(key: str) -> str:
        full = f"uav_env.{key}"
        if full not in metadata:
            raise ValueError(
                f"{source}: no metadata {full!r} (export the policy with uav-env-export)"
            )
        return metadata[full]

    if get("format") != METADATA_FORMAT:
        raise ValueError(
            f"{source}: metadata format {get('format')!r}, expected {METADATA_FORMAT!r}"
        )
    checks = [
        ("obs_dim", get("obs_dim"), str(spec.obs_dim)),
        ("observation layout", get("obs_layout"), layout_signature(spec)),
        ("act_dim", get("act_dim"), str(spec.act_dim)),
        (
            "action bounds",
            (get("action_low"), get("action_high")),
            tuple(",".join(repr(float(v)) for v in b) for b in (spec.action_low, spec.action_high)),
        ),
    ]
    for what, model, session in checks:
        if model != session:
            raise ValueError(
                f"{source} was exported for {what} {model}, the scenario has {session}: "
                "evaluate it on the scenario it was trained on"
            )


def run_files(model: Path) -> tuple[str, list[tuple[Path, str]]]:
    """(framework, [(model file, source)]) of a run directory or a model file."""
    model = model_file(model)
    if model.suffix == ".json":
        manifest = json.loads(model.read_text())
        models = manifest["models"]
        return "sb3", [(model.parent / m, f"independent[{k}]") for k, m in enumerate(models)]
    if model.suffix == ".pt":
        return "torchrl", [(model, "torchrl")]
    return "sb3", [(model, "sb3")]


def run_scenario(model_file: Path) -> Scenario:
    """The resolved scenario saved beside a model (its run directory, or the one above a
    checkpoint)."""
    for directory in (model_file.parent, model_file.parent.parent):
        if (directory / SCENARIO_FILE).exists():
            return load_resolved(directory / SCENARIO_FILE)
    raise FileNotFoundError(f"no {SCENARIO_FILE} beside {model_file}: give --preset/--override")


def output_paths(out: Path, count: int) -> list[Path]:
    """`out` for one model; ``stem_uav<k>.onnx`` for each learner of an independent run."""
    if count == 1:
        return [out]
    return [out.with_name(f"{out.stem}_uav{k}{out.suffix}") for k in range(count)]


def export_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="uav-env-export",
        description=__doc__.split("\n\n")[0],
        formatter_class=HelpFormatter,
    )
    p.add_argument("--model", type=Path, required=True, help="run directory or model file")
    p.add_argument("--out", type=Path, required=True, help="the .onnx file to write")
    p.add_argument(
        "--server", action="append", help="server to read the spec from (default: a local one)"
    )
    return p


def export_cli(argv: Sequence[str] | None = None) -> int:
    from uav_env.server import LocalServer
    from uav_env.vector import VectorClient

    args = export_parser().parse_args(argv)
    framework, files = run_files(args.model)
    scenario = run_scenario(files[0][0])
    server = None if args.server else LocalServer()
    address = list(args.server) if args.server else server.address
    try:
        with VectorClient(address, num_arenas=1, **scenario.client_kwargs()) as client:
            spec = client.spec
    finally:
        if server is not None:
            server.close()
    name = scenario.overrides.get("name", scenario.preset or "custom")
    written = []
    for (path, source), out in zip(files, output_paths(args.out, len(files)), strict=True):
        module = sb3_actor(path) if framework == "sb3" else torchrl_actor(path)
        written.append(export_module(module, spec, out, scenario=str(name), source=source))
    print("wrote " + ", ".join(str(p) for p in written), file=sys.stderr)
    return 0
