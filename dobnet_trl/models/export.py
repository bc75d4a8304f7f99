"""The exported controller: a learned actor as a plain `nn.Module` step with its recurrent state as explicit inputs
and outputs (`ControllerStep`), written with torch.export (`export_program`) or as ONNX (`export_onnx`), and read
back (`load_exported`). `python -m dobnet_trl.export` (dobnet_trl/export.py, whose docstring describes the step and
the files) is its command line.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from omegaconf import OmegaConf
from torch import nn

from dobnet_trl import files
from dobnet_trl.checkpoints import (actor_from_checkpoint, is_run_checkpoint_name, latest_checkpoint, load_checkpoint,
                                   make_method_env)
from dobnet_trl.config import method_kind
from dobnet_trl.models.plain_actor import PlainActor

__all__ = ["ControllerStep", "controller_from_actor", "controller_from_checkpoint", "export_program", "export_onnx",
           "load_exported", "interface", "check_export", "output_paths"]

INTERFACE_FILE = "controller.json"


class ControllerStep(nn.Module):
    """`forward(*inputs, *hiddens) -> (action, *next_hiddens)`, hiddens [B, H]; see the module docstring."""

    def __init__(self, actor, cell: bool = True):
        super().__init__()
        self.actor = actor if isinstance(actor, PlainActor) else PlainActor(actor)
        if any(layers != 1 for layers, _ in self.actor.hidden_shapes):
            raise NotImplementedError("ControllerStep supports single-layer GRUs only")
        if any(isinstance(b, nn.GRU) and not b.bias for b in self.actor.blocks):
            raise NotImplementedError("ControllerStep supports GRUs with biases only")
        self.cell = bool(cell)
        self.input_names = list(self.actor.input_keys)
        self.hidden_names = list(self.actor.hidden_keys)

    def forward(self, *tensors: torch.Tensor) -> tuple[torch.Tensor, ...]:
        n = len(self.input_names)
        if len(tensors) != n + len(self.hidden_names):
            raise TypeError(f"expected {n + len(self.hidden_names)} tensors: {self.input_names + self.hidden_names}")
        values = dict(zip(self.input_names, tensors[:n]))
        hiddens = [h.unsqueeze(-2) for h in tensors[n:]]
        loc, _, next_hiddens = self.actor(values, hiddens, cell=self.cell)
        return (self.actor.deterministic(loc), *[h.squeeze(-2) for h in next_hiddens])

    def example_inputs(self, batch: int = 1, sizes: Mapping[str, int] | None = None,
                       device: torch.device | str | None = None) -> tuple[torch.Tensor, ...]:
        """Zero inputs of the right shapes (input sizes from the first Linear/GRU reading them, or `sizes`)."""
        sizes = dict(sizes or {})
        out = [torch.zeros(batch, sizes.get(k) or self.input_size(k), device=device) for k in self.input_names]
        out += [torch.zeros(batch, h, device=device) for _, h in self.actor.hidden_shapes]
        return tuple(out)

    def input_size(self, key: str) -> int:
        sizes = getattr(self, "_input_sizes", None)
        if sizes is None or key not in sizes:
            raise KeyError(f"unknown size of input {key!r}: pass sizes= (controller_from_actor sets them)")
        return sizes[key]


def _env_input_sizes(env, keys: Sequence[str]) -> dict[str, int]:
    spec = env.observation_spec
    return {k: int(spec[k].shape[-1]) for k in keys}


def controller_from_actor(actor, env=None, sizes: Mapping[str, int] | None = None, cell: bool = True) -> ControllerStep:
    """ControllerStep sharing `actor`'s weights; input sizes from env's observation spec (or `sizes`). cell: the
    written-out GRU step (default; exportable to ONNX and compilable) or nn.GRU (bit-identical to TorchRL)."""
    step = ControllerStep(actor, cell=cell)
    found = dict(sizes or {})
    if env is not None:
        found.update(_env_input_sizes(env, [k for k in step.input_names if k not in found]))
    missing = [k for k in step.input_names if k not in found]
    if missing:
        raise ValueError(f"sizes of inputs {missing} unknown: pass env= or sizes=")
    step._input_sizes = found
    return step.eval()


def interface(step: ControllerStep, method: str = "", extra: Mapping[str, Any] | None = None) -> dict:
    """The exported step's calling convention (what the .pt2 / .onnx files carry as controller.json)."""
    return {
        "method": method,
        "inputs": [{"name": k, "shape": ["batch", step.input_size(k)]} for k in step.input_names]
        + [{"name": k, "shape": ["batch", h], "initial": "zeros at an episode start"}
           for k, (_, h) in zip(step.hidden_names, step.actor.hidden_shapes)],
        "outputs": [{"name": "action", "shape": ["batch", step.actor.action_size], "unit": "N"}]
        + [{"name": f"next_{k}", "shape": ["batch", h]}
           for k, (_, h) in zip(step.hidden_names, step.actor.hidden_shapes)],
        "action_distribution": step.actor.dist,
        "action_low": step.actor.action_bounds[0] if step.actor.action_bounds else None,
        "action_high": step.actor.action_bounds[1] if step.actor.action_bounds else None,
        **dict(extra or {}),
    }


def controller_from_checkpoint(checkpoint: str | Path | dict) -> tuple[ControllerStep, dict]:
    """(ControllerStep, interface dict) of a training checkpoint (dobnet_trl.checkpoints: "cfg", "actor", ...)."""
    state = checkpoint if isinstance(checkpoint, dict) else load_checkpoint(checkpoint)
    cfg = OmegaConf.create(state["cfg"])
    kind = method_kind(str(cfg.method.name))
    if kind != "learned":
        raise ValueError(f"method {cfg.method.name!r} is {kind}: only learned methods export")
    env = make_method_env(cfg, num_envs=1, randomize=False)
    actor, env = actor_from_checkpoint(state, env=env)
    actor.eval()
    step = controller_from_actor(actor, env)
    info = interface(step, str(cfg.method.name), {"dt": float(cfg.env.dt), "frames": int(state.get("frames", 0))})
    return step, info


# ---------------------------------------------------------------------------------------------------- writers
def _dynamic_shapes(step: ControllerStep, dynamic_batch: bool):
    if not dynamic_batch:
        return None
    batch = torch.export.Dim("batch", min=1, max=1 << 20)
    # forward(*tensors): the variadic argument is one tuple entry of the spec
    return {"tensors": tuple({0: batch} for _ in range(len(step.input_names) + len(step.hidden_names)))}


def export_program(step: ControllerStep, path: str | Path | None = None, batch: int = 2, dynamic_batch: bool = True,
                   info: Mapping[str, Any] | None = None):
    """torch.export the step (batch dim dynamic by default; traced at `batch` >= 2, which avoids the 0/1
    specialisation) and optionally save it with the interface as extra file controller.json."""
    args = step.example_inputs(max(batch, 2) if dynamic_batch else batch)
    with torch.no_grad():
        program = torch.export.export(step, args, dynamic_shapes=_dynamic_shapes(step, dynamic_batch))
    if path is not None:
        extra = {INTERFACE_FILE: json.dumps(dict(info or interface(step)), indent=2)}
        # a file object is written as is (a staging name need not end in .pt2, which a path must)
        torch.export.save(program, path if hasattr(path, "write") else str(path), extra_files=extra)
    return program


def load_exported(path: str | Path) -> tuple[nn.Module, dict]:
    """(callable module, interface dict) of a .pt2 written by `export_program`."""
    extra = {INTERFACE_FILE: ""}
    program = torch.export.load(str(path), extra_files=extra)
    return program.module(), json.loads(extra[INTERFACE_FILE] or "{}")


def export_onnx(step: ControllerStep, path: str | Path, info: Mapping[str, Any] | None = None, batch: int = 1,
                dynamic_batch: bool = True, opset: int = 17) -> Path:
    """The step as ONNX (TorchScript-based exporter, which needs no onnxscript; the batch axis dynamic), with the
    interface in the model's metadata ("controller.json")."""
    import warnings

    import onnx

    path = Path(path)
    names_in = step.input_names + step.hidden_names
    names_out = ["action"] + [f"next_{k}" for k in step.hidden_names]
    args = step.example_inputs(batch)
    dynamic_axes = {n: {0: "batch"} for n in names_in + names_out} if dynamic_batch else None
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation notice and its GRU batch-size note
        torch.onnx.export(step, args, str(path), input_names=names_in, output_names=names_out,
                          dynamic_axes=dynamic_axes, opset_version=opset, dynamo=False)
    model = onnx.load(str(path))
    entry = model.metadata_props.add()
    entry.key, entry.value = INTERFACE_FILE, json.dumps(dict(info or interface(step)))
    onnx.save(model, str(path))
    return path


def onnx_session(path: str | Path, threads: int = 1):
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = threads
    return ort.InferenceSession(str(path), sess_options=options, providers=["CPUExecutionProvider"])


def run_onnx(session, step_or_names, *tensors: torch.Tensor) -> tuple[torch.Tensor, ...]:
    names = step_or_names if isinstance(step_or_names, list) else step_or_names.input_names + step_or_names.hidden_names
    feeds = {n: t.detach().cpu().numpy() for n, t in zip(names, tensors)}
    return tuple(torch.from_numpy(o) for o in session.run(None, feeds))


def check_export(step: ControllerStep, program, onnx_path: Path | None, batch: int = 3,
                 atol: float = 1e-4) -> list[str]:
    """Compare the eager step, the exported program and ONNX on random inputs; returns report lines."""
    gen = torch.Generator().manual_seed(0)
    args = tuple(torch.randn(t.shape, generator=gen) for t in step.example_inputs(batch))
    with torch.no_grad():
        ref = step(*args)
        lines = []
        got = program.module()(*args)
        err = max(float((a - b).abs().max()) for a, b in zip(ref, got))
        lines.append(f"torch.export program vs eager: max abs diff {err:.2e}")
        if err > atol * 120:
            raise RuntimeError(lines[-1])
        if onnx_path is not None:
            try:
                session = onnx_session(onnx_path)
            except ImportError:
                lines.append("onnxruntime not installed: ONNX model not checked")
            else:
                got = run_onnx(session, step, *args)
                err = max(float((a - b).abs().max()) for a, b in zip(ref, got))
                lines.append(f"ONNX (onnxruntime) vs eager: max abs diff {err:.2e}")
                if err > atol * 120:
                    raise RuntimeError(lines[-1])
    return lines


def output_paths(checkpoint: str | Path, out: str | Path, onnx: str | Path | None, force: bool) -> list[Path]:
    """The files export will write, checked before anything is exported: never the checkpoint it reads (nor any
    training checkpoint), never the same file twice, and an existing file only with --force. Raises ValueError or
    FileExistsError naming the file."""
    source = Path(checkpoint)
    source = latest_checkpoint(source) if source.is_dir() else source
    targets = [Path(out)] + ([Path(onnx)] if onnx else [])
    if len(targets) == 2 and files.same_path(targets[0], targets[1]):
        raise ValueError(f"--out and --onnx name the same file {targets[0]}: give the ONNX model its own name")
    for target in targets:
        if target.is_dir():
            raise IsADirectoryError(f"{target} is a folder: name the file to write, e.g. {target / 'controller.pt2'}")
        if files.same_path(target, source) or (target.exists() and source.exists() and os.path.samefile(target, source)):
            raise ValueError(f"{target} is the checkpoint being exported: writing the controller there would "
                             "destroy it; choose another --out (e.g. controller.pt2)")
        if target.exists() and is_run_checkpoint_name(target.name):
            raise ValueError(f"{target} is a training checkpoint: export never replaces one (not even with --force); "
                             "choose another name")
        if target.exists() and not force:
            raise FileExistsError(f"{target} exists: choose another name, or add --force to replace it")
        files.check_writable_folder(target.parent if str(target.parent) else Path("."), str(target))
    return targets
