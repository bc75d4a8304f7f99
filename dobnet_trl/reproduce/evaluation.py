"""Every final on the comparison's realisations (its scenario, and `collected` for large-trained ones, the
oracle ratio attached) and under the constant push; an evaluation of the same checkpoint and realisations is
reused."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from dobnet_trl.reproduce.common import ALSO_EVALUATED_ON, CLASSICAL, EVALUATION, REPO, rel


def evaluate_finals(finals: dict[tuple[str, str], dict[int, dict]], out_root: Path) -> None:
    """Every final on its scenario (and `collected` for large-trained ones), the oracle ratio attached; an
    evaluation of the same checkpoint on the same realisations is reused; the classical methods' arrays for the
    figures too (their tables come from results/<scenario>/)."""
    import hashlib

    import torch

    from dobnet_trl.evaluation.compare import realisation_sha256, stale_reasons
    from dobnet_trl.config import compose
    from dobnet_trl.evaluation.evaluate import run_evaluation

    torch.set_num_threads(1)
    scenarios = sorted({ev for (_, s) in finals for ev in [s] + ALSO_EVALUATED_ON.get(s, [])})
    shas = {ev: realisation_sha256(compose([f"disturbance={ev}", *EVALUATION], config_name="evaluate"))
            for ev in scenarios}
    jobs = [(m, ev, s, rec["checkpoint"]) for (m, train_s), seeds in finals.items() for s, rec in seeds.items()
            for ev in [train_s] + ALSO_EVALUATED_ON.get(train_s, [])]
    jobs += [(m, ev, None, None) for ev in scenarios for m in CLASSICAL]
    for method, ev, seed, ckpt in jobs:
        out = out_root / "evals" / ev / (f"{method}-s{seed}.json" if seed is not None else f"classical/{method}.json")
        expected: dict[str, Any] = {"method": method, "disturbance": ev, "episodes": 100, "seed": 1000,
                                    "realisation_sha256": shas[ev]}
        if ckpt is not None:
            expected["checkpoint_sha256"] = hashlib.sha256(Path(ckpt).read_bytes()).hexdigest()
        stored = json.loads(out.read_text()) if out.is_file() else None
        fresh = stored is not None and not stale_reasons(stored, expected)
        if fresh and out.with_suffix(".npz").is_file():
            continue
        # A fresh record without its arrays (they are not in git: a fresh clone, or evaluated in another checkout)
        # is evaluated again for the figures' arrays into a side file; the record is kept unless the numbers moved
        # by more than float32 noise (then the new one replaces it, said so).
        target = out.with_name(f".{out.stem}.rerun.json") if fresh else out
        oracle = REPO / "results" / ev / "trajopt.json"
        overrides = [f"+method={method}", f"disturbance={ev}", *EVALUATION, f"out={target}", "overwrite=true"]
        overrides += [f"oracle={oracle}"] if method != "trajopt" else []
        overrides += [f"checkpoint={ckpt}"] if ckpt else []
        out.parent.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(1000)  # as compare does before each method
        metrics = run_evaluation(compose(overrides, config_name="evaluate"), quiet=True)
        d_new = metrics["distance"]["steps_101_200"]["median"]
        note = ""
        if fresh:
            d_old = stored["distance"]["steps_101_200"]["median"]
            target.with_suffix(".npz").replace(out.with_suffix(".npz"))
            if abs(d_new - d_old) <= 1e-6 + 1e-5 * abs(d_old):
                target.unlink()
                note = " (its record kept: the arrays only were missing)"
            else:
                target.replace(out)
                note = f" (the record had {d_old:.6f} m: replaced)"
        print(f"[reproduce] evaluated {method}{'' if seed is None else f' s{seed}'} on {ev}: median d 101-200 "
              f"{d_new:.3f} m -> {rel(out)}{note}", flush=True)


# The constant-push test (dobnet_trl.evaluate.constant_push_error): 0.5 x u_max on x, 16 episodes, seed 1000
PUSH = {"axis": 0, "fraction": 0.5, "episodes": 16, "seed": 1000}
PUSH_CLASSICAL = ["rise", "dobc"]  # the baselines for scale (the oracle reads the future; the MPC predicts it)


def evaluate_pushes(finals: dict[tuple[str, str], dict[int, dict]], out_root: Path) -> None:
    """Every final's steady error under a constant push (evals/push/<scenario>/<method>-s<seed>.json), and RISE's
    and DOBC's once (evals/push/classical/); a record of the same checkpoint and test is reused."""
    import hashlib

    import torch

    from dobnet_trl import files
    from dobnet_trl.evaluation.evaluate import constant_push_error

    torch.set_num_threads(1)
    jobs = [(m, rec["checkpoint"], out_root / "evals" / "push" / s / f"{m}-s{seed}.json")
            for (m, s), seeds in finals.items() for seed, rec in seeds.items()]
    jobs += [(m, None, out_root / "evals" / "push" / "classical" / f"{m}.json") for m in PUSH_CLASSICAL]
    for method, ckpt, out in jobs:
        expected = {"method": method, **PUSH,
                    "checkpoint_sha256": hashlib.sha256(Path(ckpt).read_bytes()).hexdigest() if ckpt else None}
        if out.is_file() and all(json.loads(out.read_text()).get(k) == v for k, v in expected.items()):
            continue
        error = constant_push_error(method, ckpt, axis=PUSH["axis"], fraction=PUSH["fraction"],
                                    episodes=PUSH["episodes"], seed=PUSH["seed"])
        out.parent.mkdir(parents=True, exist_ok=True)
        files.write_atomic(out, files.json_writer({**expected, "steady_error_m": error}))
        print(f"[reproduce] constant push {method}{'' if ckpt is None else ' ' + Path(ckpt).name}: steady error "
              f"{100 * error:.2f} cm -> {rel(out)}", flush=True)
