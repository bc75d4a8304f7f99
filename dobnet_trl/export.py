"""Export a learned controller for onboard use: `python -m dobnet_trl.export CHECKPOINT --out controller.pt2`.

The TorchRL actor (a ProbabilisticActor over a TensorDictSequential of TensorDictModules and GRUModules, see
dobnet_trl/models/networks.py) becomes a plain `nn.Module` with the recurrent state as explicit inputs and outputs:

    step(*inputs, *hiddens) -> (action, *next_hiddens)

`inputs` are the method's input keys in its order (DOB-Net: observation [B, 6], prev_action [B, 3] = the applied
force u_{t-1}, zero at an episode start) and `hiddens` its GRU states in order, each [B, H], named as in the
TorchRL actor (DOB-Net: observer_hidden, dynamics_hidden). So for DOB-Net: `step(observation, prev_action,
observer_hidden, dynamics_hidden) -> (action, next_observer_hidden, next_dynamics_hidden)`. Resetting at an episode start is the caller's job: pass zeros. The action is the deterministic
one, exactly what TorchRL's `ExplorationType.DETERMINISTIC` gives (`deterministic_sample`), in newtons: for the
Gaussian head (`method.distribution: normal`, an IndependentNormal on u_max * tanh(.)) its mean; for the TanhNormal
head the Normal's mean through its transforms, u_max * clamp(tanh(loc), +-(1 - 1e-6)). Both stay inside +-u_max,
the thrust limits at which the vehicle saturates (the environment clips to them).

The module shares the actor's weights (it holds the actor's own sub-modules, no copy: dobnet_trl.models.plain_actor). Written files:
- `--out X.pt2`: `torch.export.save` of the exported program, with the interface in the extra file
  "controller.json" (input/output names and shapes, method, u_max, dt). Load with
  `torch.export.load(path).module()`; `load_exported(path)` returns (module, interface).
- `--onnx X.onnx` (needs onnx + onnxruntime: `pip install -e .[export]`): the same step as an ONNX graph, the
  interface in its metadata ("controller.json"); checked against the eager module with onnxruntime when present.
Checks: after exporting, the eager module, the exported program and (if written) the ONNX model are run on random
inputs and compared; `tests/test_export.py` compares them with the TorchRL policy over whole episodes.
"""

from __future__ import annotations

import argparse
import sys

import torch

from dobnet_trl import files
from dobnet_trl.checkpoints import TrainingError
from dobnet_trl.models.export import check_export, controller_from_checkpoint, export_onnx, export_program, output_paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dobnet_trl.export", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", help="a training checkpoint (.pt) or a run folder (its final.pt)")
    parser.add_argument("--out", default="controller.pt2", help="torch.export file to write (default controller.pt2)")
    parser.add_argument("--onnx", default=None, help="also write this ONNX file")
    parser.add_argument("--static-batch", type=int, default=None,
                        help="export for this fixed batch size (default: dynamic batch)")
    parser.add_argument("--force", action="store_true",
                        help="replace existing --out / --onnx files (a training checkpoint is never replaced)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        out, *onnx = output_paths(args.checkpoint, args.out, args.onnx, args.force)
        if onnx:
            try:
                import onnx as _onnx  # noqa: F401  (the [export] extra: checked before anything is written)
            except ImportError:
                raise ValueError("--onnx needs the onnx package (and onnxruntime to check the model): "
                                 "pip install -e '.[export]'") from None
        step, info = controller_from_checkpoint(args.checkpoint)
    except (OSError, ValueError, TrainingError) as err:  # a refusal or an unreadable checkpoint: one line
        print(f"export: error: {err}", file=sys.stderr)
        return 1
    dynamic = args.static_batch is None
    # Each file is written under a temporary name and renamed into place once complete (dobnet_trl.files): an
    # export that fails half-way leaves the earlier file, if any, as it was.
    program = None

    def write_program(tmp: Path) -> None:
        nonlocal program
        with tmp.open("wb") as handle:
            program = export_program(step, handle, batch=args.static_batch or 2, dynamic_batch=dynamic, info=info)

    files.write_atomic(out, write_program)
    onnx_path = None
    if onnx:
        files.write_atomic(onnx[0], lambda tmp: export_onnx(step, tmp, info=info, batch=args.static_batch or 1,
                                                           dynamic_batch=dynamic))
        onnx_path = onnx[0]
    signature = ", ".join(step.input_names + step.hidden_names)
    outputs = ", ".join(["action"] + [f"next_{k}" for k in step.hidden_names])
    print(f"[export] {info['method']}: step({signature}) -> ({outputs}); hidden sizes "
          f"{[h for _, h in step.actor.hidden_shapes]}, zeros at an episode start")
    print(f"[export] wrote {out}" + (f" and {onnx_path}" if onnx_path else ""))
    for line in check_export(step, program, onnx_path, batch=1 if not dynamic else 3):
        print(f"[export] {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
