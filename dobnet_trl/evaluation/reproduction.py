"""The reproduction's numbers, from result JSONs only (no torch): seed tables (median over seeds with the seeds'
min-max), the shipped checkpoint's selection by training return, and the paper's claims of sections V.B-V.D with a
verdict computed by a stated rule. `scripts/reproduce.py` trains and evaluates; this module reads what it wrote
(or, before the reproduction has run, the single-seed shipped results in results/<scenario>/).

A *view* is what every function here reads:

    {"metrics":  {scenario: {method: [metrics JSON per seed]}},
     "training": {scenario: {method: [{"seed", "reward", "training_distance", "frames", "recipe"} per seed]}},
     "source": "a sentence naming where the numbers come from", "single_seed": bool}
"""

from __future__ import annotations

import json
import math
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from dobnet_trl.evaluation.plotting import LABELS

LEARNED = ("a2c", "hwa2c_x", "hwa2c_xu", "ra2c_x", "ra2c_xu", "dobnet_n3", "dobnet_n64")
CLASSICAL = ("rise", "dobc", "predictive_mpc", "trajopt")
PAPER_CAUSAL = ("rise", "dobc") + LEARNED  # the paper's methods without the oracle (predictive_mpc is ours)
EVAL_SCENARIOS = {"small": "small", "large": "large", "collected": "large"}  # evaluation -> training scenario

# (column, getter, digits): what a seed table shows. The ratio is the paper's: the method's median distance over the
# oracle's (trajectory optimisation) on the same realisations; here over steps 101-200 (evaluate.add_oracle_ratio).
METRICS: tuple[tuple[str, Callable[[Mapping], float | None], int], ...] = (
    ("median d 1-100 [m]", lambda r: r["distance"]["steps_1_100"]["median"], 3),
    ("median d 101-200 [m]", lambda r: r["distance"]["steps_101_200"]["median"], 3),
    ("converged R median [m]", lambda r: r["converged_radius"]["median"], 3),
    ("converged R p95 [m]", lambda r: r["converged_radius"]["p95"], 3),
    ("return", lambda r: r["return_mean"], 1),
    ("ratio to oracle [%]", lambda r: oracle_percent(r), 1),  # (defined below)
)


def d_late(r: Mapping) -> float:
    return r["distance"]["steps_101_200"]["median"]


def d_early(r: Mapping) -> float:
    return r["distance"]["steps_1_100"]["median"]


def episode_return(r: Mapping) -> float:
    """The paper's return (the sum of -||q - q_target||^2 rewards over the episode), mean over episodes."""
    return r["return_mean"]


def radius(r: Mapping) -> float:
    return r["converged_radius"]["median"]


def ratio(r: Mapping) -> float:
    return 100 * r["median_ratio_to_oracle"]


def oracle_percent(r: Mapping) -> float | None:
    """The ratio to the oracle in %, None where there is none (the oracle's own row)."""
    return None if r.get("median_ratio_to_oracle") is None else ratio(r)


# ---------------------------------------------------------------------------------------------------- tables
def spread(values: Iterable[float | None]) -> tuple[float, float, float] | None:
    """(median, min, max) over seeds of the values given (None: not measured for that seed); None if none."""
    found = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not found:
        return None
    return statistics.median(found), min(found), max(found)


def format_spread(stat: tuple[float, float, float] | None, digits: int, seeds: int) -> str:
    """'0.170 [0.169-0.201]' (median [min-max] over seeds), '-49.5 [-50.3 to -48.7]' where a bound is negative
    (a dash would read as a minus sign); one seed: the value alone; '-' if not measured."""
    if stat is None:
        return "-"
    med, lo, hi = stat
    if seeds == 1:
        return f"{med:.{digits}f}"
    between = " to " if lo < 0 else "-"
    return f"{med:.{digits}f} [{lo:.{digits}f}{between}{hi:.{digits}f}]"


def seed_table(per_method: Mapping[str, Sequence[Mapping]]) -> str:
    """Markdown: one row per method (the paper's order, then others), each METRICS column the median over the
    method's seeds with the min-max in brackets; the seeds column counts them."""
    head = "| method | seeds | " + " | ".join(name for name, _, _ in METRICS) + " |"
    lines = [head, "|" + "---|" * (len(METRICS) + 2)]
    order = [m for m in LABELS if m in per_method] + sorted(set(per_method) - set(LABELS))
    for m in order:
        runs = list(per_method[m])
        cells = [format_spread(spread(_get(get, r) for r in runs), digits, len(runs)) for _, get, digits in METRICS]
        lines.append(f"| {LABELS.get(m, m)} | {len(runs)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _get(get: Callable[[Mapping], float | None], r: Mapping) -> float | None:
    try:
        return get(r)
    except (KeyError, TypeError):  # a JSON without that metric (an older evaluation)
        return None


# The DAgger rounds whose student episodes stand for a clone's end of training (the paper's Fig. 3 reads the end of
# the RL curves): 10 of the default 60 rounds, enough to average out the round-to-round noise of 64 episodes.
TRAINING_ROUNDS = 10


def training_distance(warm_start: Mapping[str, Any] | None, last: int = TRAINING_ROUNDS) -> float | None:
    """A clone's counterpart of the RL training return: the mean over its last `last` DAgger rounds of the student's
    median distance 101-200 on its own training episodes (exploration noise on, the teacher driving none of them).
    Training data only, like the return: no evaluation episode. None without a DAgger history."""
    rounds = [h["student_distance_101_200"] for h in (warm_start or {}).get("history") or []
              if "round" in h and h.get("student_distance_101_200") is not None
              and math.isfinite(float(h["student_distance_101_200"]))]
    return statistics.fmean(float(d) for d in rounds[-last:]) if rounds else None


# ------------------------------------------------------------------------------------------------- selection
def select_best(rewards: Mapping[int, float | None]) -> int:
    """The seed whose final checkpoint recorded the highest training return (mean of its last training episodes).
    Only training data decides: the evaluation episodes are the test set. Ties: the lowest seed. NaN or missing
    rewards (no episode finished) never win; if no seed has one, ValueError."""
    valid = {s: float(r) for s, r in rewards.items() if r is not None and math.isfinite(float(r))}
    if not valid:
        raise ValueError(f"no seed recorded a finite training reward: {dict(rewards)}")
    return max(sorted(valid), key=lambda s: valid[s])


def select_seed(records: Mapping[int, Mapping[str, Any]]) -> tuple[int, str]:
    """The seed to ship and what chose it, from training data only: the highest training return where any seed
    finished RL episodes ("reward"); for clones without RL frames (no training return), the lowest final cloning
    loss on the clone's own training pool ("clone_loss"); ties: the lowest seed. ValueError if neither exists."""
    rewards = {s: r.get("reward") for s, r in records.items()}
    if any(v is not None and math.isfinite(float(v)) for v in rewards.values()):
        return select_best(rewards), "training reward_mean"
    losses = {s: float(r["clone_loss"]) for s, r in records.items()
              if r.get("clone_loss") is not None and math.isfinite(float(r["clone_loss"]))}
    if not losses:
        raise ValueError(f"no seed recorded a finite training reward or cloning loss: {dict(records)}")
    return min(sorted(losses), key=lambda s: losses[s]), "final cloning loss (no RL frames)"


# ----------------------------------------------------------------------------------------------------- claims
@dataclass(frozen=True)
class Outcome:
    measured: str
    verdict: str            # "reproduced" | "not reproduced" | "not comparable"
    reason: str = ""


@dataclass(frozen=True)
class Claim:
    section: str
    text: str                # our paraphrase of the paper's statement
    paper: str               # what the paper reports for it
    judge: Callable[[dict], Outcome]
    caveat: str = ""         # why ours may differ for a reason outside the methods: added to a failing verdict


def _vals(view: dict, scenario: str, method: str, get: Callable[[Mapping], float]) -> list[float] | None:
    runs = view["metrics"].get(scenario, {}).get(method)
    return [get(r) for r in runs] if runs else None


def _finite(runs: Sequence[Mapping], key: str) -> list[float]:
    return [float(r[key]) for r in runs if r.get(key) is not None and math.isfinite(float(r[key]))]


def _training(view: dict, scenario: str, method: str) -> tuple[list[float], str] | None:
    """A method's end-of-training score per seed and its kind: "reward" (RL training return, higher is better)
    where its seeds finished RL episodes, else "distance" (training_distance of a clone, lower is better)."""
    runs = view["training"].get(scenario, {}).get(method) or []
    if rewards := _finite(runs, "reward"):
        return rewards, "reward"
    if distances := _finite(runs, "training_distance"):
        return distances, "distance"
    return None


TRAINING_UNITS = {"reward": "", "distance": " m"}
TRAINING_DIGITS = {"reward": 1, "distance": 3}


def _short(values: list[float], digits: int) -> str:
    return format_spread(spread(values), digits, len(values))


def _budget_reason(view: dict, scenario: str, methods: Sequence[str]) -> str:
    """Why learned models cannot be ranked against each other ('' if they can): each method's recipes and budgets
    (frames, algorithm, environments, warm start) must be one and the same, or the ranking measures the budgets."""
    recipes = {m: sorted({r["recipe"] for r in view["training"].get(EVAL_SCENARIOS.get(scenario, scenario), {}).get(m, [])})
               for m in methods if m in LEARNED}
    if any(not r for r in recipes.values()):
        missing = [m for m, r in recipes.items() if not r]
        return f"no training record for {', '.join(missing)}"
    distinct = {tuple(r) for r in recipes.values()}
    if len(distinct) <= 1:
        return ""
    return "budgets differ: " + "; ".join(f"{LABELS[m]} {', '.join(r)}" for m, r in recipes.items())


def _order(a: list[float], b: list[float], lower: bool) -> str:
    """'holds' if a beats b on the medians over seeds and the seeds' ranges do not overlap; 'tie' if the medians
    agree with the claim but the ranges overlap; 'fails' otherwise. One seed each: the two values decide."""
    (ma, la, ha), (mb, lb, hb) = spread(a), spread(b)
    if not lower:
        ma, la, ha, mb, lb, hb = -ma, -ha, -la, -mb, -hb, -lb
    if ma >= mb:
        return "fails"
    return "holds" if ha < lb else "tie"


def _pairs(view: dict, scenario: str, pairs: Sequence[tuple[str, str]], get: Callable[[Mapping], float] | None,
           lower: bool, digits: int) -> Outcome:
    """A claim 'first beats second' for each pair, on one scenario's metric (get) or end-of-training score (None:
    the RL training return, higher is better, or a clone's training distance, lower is better; `lower` and `digits`
    then follow the kind)."""
    lines, failed, ties, missing, kinds = [], [], [], [], set()
    for a, b in pairs:
        if get is None:
            ta, tb = _training(view, scenario, a), _training(view, scenario, b)
            va, vb = (ta[0] if ta else None), (tb[0] if tb else None)
            if ta and tb and ta[1] != tb[1]:  # a return against a distance: no order
                return Outcome(f"{LABELS[a]} {ta[1]} vs {LABELS[b]} {tb[1]}", "not comparable",
                               f"{LABELS[a]} and {LABELS[b]} record different training scores (RL return, clone "
                               "distance)")
        else:
            va, vb = _vals(view, scenario, a, get), _vals(view, scenario, b, get)
        if va is None or vb is None:
            missing.append(a if va is None else b)
            continue
        pair_lower, pair_digits, unit = lower, digits, ""
        if get is None:
            kind = ta[1]
            kinds.add(kind)
            pair_lower, pair_digits, unit = kind == "distance", TRAINING_DIGITS[kind], TRAINING_UNITS[kind]
        result = _order(va, vb, pair_lower)
        lines.append(f"{LABELS[a]} {_short(va, pair_digits)}{unit} vs {LABELS[b]} {_short(vb, pair_digits)}{unit}")
        (failed if result == "fails" else ties if result == "tie" else []).append(f"{LABELS[a]} vs {LABELS[b]}")
    if "distance" in kinds:  # say which score stands for the reward
        lines[0] = f"({TRAINING_SCORE}) " + lines[0]
    if missing:
        return Outcome("; ".join(lines) or "-", "not comparable",
                       f"not measured: {', '.join(LABELS[m] for m in sorted(set(missing)))}")
    learned = sorted({m for p in pairs for m in p if m in LEARNED})
    if any(a in LEARNED and b in LEARNED for a, b in pairs):  # a ranking of learned models: equal budgets only
        why = _budget_reason(view, scenario, learned)
        if why:
            return Outcome("; ".join(lines), "not comparable", why)
    return _verdict("; ".join(lines), failed, ties)


def _verdict(measured: str, failed: list[str], ties: list[str]) -> Outcome:
    if failed:
        return Outcome(measured, "not reproduced", "the opposite order: " + ", ".join(failed))
    if ties:
        return Outcome(measured, "not reproduced", "the seeds' ranges overlap (a tie): " + ", ".join(ties))
    return Outcome(measured, "reproduced")


def _each(view: dict, scenarios: Sequence[str], methods: Sequence[str], test: Callable[[str, str], tuple[str, bool] | None],
          ) -> Outcome:
    """A claim about every method on its own (no ranking of methods, so budgets do not matter): test returns
    (measured text, holds) per method and scenario, None if not measured."""
    lines, failed, missing = [], [], []
    for s in scenarios:
        for m in methods:
            got = test(s, m)
            if got is None:
                missing.append(f"{LABELS[m]} ({s})")
                continue
            text, holds = got
            lines.append(f"{LABELS[m]} ({s}) {text}")
            if not holds:
                failed.append(f"{LABELS[m]} ({s})")
    measured = "; ".join(lines) or "-"
    if missing and not lines:
        return Outcome(measured, "not comparable", "not measured: " + ", ".join(missing))
    out = _verdict(measured, failed, [])
    if out.verdict == "not reproduced":
        out = Outcome(measured, out.verdict, "fails for " + ", ".join(failed))
    return out


def _threshold(view: dict, scenario: str, method: str, get: Callable[[Mapping], float], limit: float,
               above: bool, digits: int, unit: str) -> Outcome:
    v = _vals(view, scenario, method, get)
    if v is None:
        return Outcome("-", "not comparable", f"{LABELS[method]} not measured on {scenario}")
    med, lo, hi = spread(v)
    holds = (lo > limit) if above else (hi <= limit)  # every seed on the claimed side
    text = f"{LABELS[method]} {_short(v, digits)} {unit}".strip()
    if holds:
        return Outcome(text, "reproduced")
    return Outcome(text, "not reproduced", f"{'not above' if above else 'above'} {limit:g} {unit} for "
                   f"{'every' if len(v) > 1 else 'the'} seed".strip())


def _self_compare(view: dict, method: str, first: tuple[str, Callable], second: tuple[str, Callable], digits: int,
                  unit: str = "m") -> tuple[str, bool] | None:
    """first < second for one method (each seed's pair of numbers: the medians over seeds compared)."""
    a = _vals(view, first[0], method, first[1])
    b = _vals(view, second[0], method, second[1])
    if a is None or b is None:
        return None
    if first[0] == second[0]:
        text = f"{_short(a, digits)} < {_short(b, digits)} {unit}"
    else:  # two scenarios: name each number's
        text = f"{first[0]} {_short(a, digits)} < {second[0]} {_short(b, digits)} {unit}"
    return text.rstrip(), statistics.median(a) < statistics.median(b)


COLLECTED_CAVEAT = ("the paper's tank record exceeds its training amplitudes, a harder test than `large`; our "
                    "measured ocean records are an easier one (mostly heave: RISE's and DOBC's converged radius is "
                    "about 1 cm on them, 0.40-0.43 m on `large`)")


def claims() -> list[Claim]:
    """The paper's claims of sections V.B-V.D, paraphrased, each with the rule that judges ours."""
    hist = ("hwa2c_x", "hwa2c_xu", "ra2c_x", "ra2c_xu")
    return [
        Claim("V.B", "History information raises the training reward above plain A2C (every history-window, "
              "recurrent and DOB-Net policy), small and large", "Fig. 3 (curves, no numbers)",
              lambda v: _both(v, lambda s: _pairs(v, s, [(m, "a2c") for m in hist + ("dobnet_n3", "dobnet_n64")],
                                                   None, lower=False, digits=1))),
        Claim("V.B", "On small disturbances the ways of using history end at nearly the same reward (rule: the "
              "four HWA2C/RA2C medians within 10 % of their median)", "Fig. 3a",
              lambda v: _close_rewards(v, "small", hist, 0.10)),
        Claim("V.B", "On large disturbances, adding past actions raises the reward (HWA2C-xu > HWA2C-x, "
              "RA2C-xu > RA2C-x)", "Fig. 3b",
              lambda v: _pairs(v, "large", [("hwa2c_xu", "hwa2c_x"), ("ra2c_xu", "ra2c_x")], None, False, 1)),
        Claim("V.B", "On large disturbances, a recurrent network beats the history window (RA2C > HWA2C, x and xu)",
              "Fig. 3b", lambda v: _pairs(v, "large", [("ra2c_x", "hwa2c_x"), ("ra2c_xu", "hwa2c_xu")], None,
                                          False, 1)),
        Claim("V.B", "DOB-Net with the larger embedding (n=64) reaches a higher reward than n=3", "Fig. 3",
              lambda v: _both(v, lambda s: _pairs(v, s, [("dobnet_n64", "dobnet_n3")], None, False, 1))),
        Claim("V.C", "Every method is closer to the target in the second half-episode than in the first "
              "(median distance, steps 101-200 below steps 1-100)", "Fig. 4, 5",
              lambda v: _each(v, ("small", "large"), PAPER_CAUSAL + ("trajopt",),
                              lambda s, m: _self_compare(v, m, (s, d_late), (s, d_early), 3))),
        Claim("V.C", "In the second half, the history-window and recurrent policies beat A2C", "Fig. 4, 5",
              lambda v: _both(v, lambda s: _pairs(v, s, [(m, "a2c") for m in hist], d_late, True, 3))),
        Claim("V.C", "In the second half, the history-window and recurrent policies beat RISE and DOBC",
              "Fig. 4, 5", lambda v: _both(v, lambda s: _pairs(v, s, [(m, c) for m in hist for c in ("rise", "dobc")],
                                                               d_late, True, 3))),
        Claim("V.C", "Past actions as input help: HWA2C-xu and RA2C-xu below their -x versions (second half)",
              "Fig. 4, 5", lambda v: _both(v, lambda s: _pairs(v, s, [("hwa2c_xu", "hwa2c_x"), ("ra2c_xu", "ra2c_x")],
                                                               d_late, True, 3))),
        Claim("V.C", "RA2C-xu is the best of the history-window and recurrent baselines (second half)",
              "Fig. 4, 5", lambda v: _both(v, lambda s: _pairs(v, s, [("ra2c_xu", m) for m in hist if m != "ra2c_xu"],
                                                               d_late, True, 3))),
        Claim("V.C", "DOB-Net n=64 beats the classical controllers RISE and DOBC (second half)", "Fig. 4, 5",
              lambda v: _both(v, lambda s: _pairs(v, s, [("dobnet_n64", "rise"), ("dobnet_n64", "dobc")], d_late,
                                                  True, 3))),
        Claim("V.C", "DOB-Net n=64 beats every other learned method (second half), n=64 ahead of n=3",
              "Fig. 4, 5", lambda v: _both(v, lambda s: _pairs(v, s, [("dobnet_n64", m) for m in LEARNED
                                                                      if m != "dobnet_n64"], d_late, True, 3))),
        Claim("V.C", "A large gap to the oracle remains (rule: DOB-Net n=64 above 150 % of the oracle's median "
              "distance)", "502 % (small), 187 % (large)",
              lambda v: _both(v, lambda s: _threshold(v, s, "dobnet_n64", ratio, 150.0, True, 0, "%"))),
        Claim("V.C", "The gap to the oracle is smaller under the larger disturbances (ratio on large below the "
              "ratio on small)", "502 % -> 187 %",
              lambda v: _each(v, ("large",), ("dobnet_n64",),
                              lambda s, m: _self_compare(v, m, ("large", ratio), ("small", ratio), 0, "%"))),
        Claim("V.C", "Stronger disturbances worsen every method (second-half distance larger on large than on "
              "small)", "Fig. 4 vs 5",
              lambda v: _each(v, ("small",), PAPER_CAUSAL + ("trajopt",),
                              lambda s, m: _self_compare(v, m, ("small", d_late), ("large", d_late), 3))),
        Claim("V.C", "DOB-Net n=64's converged region (R, max distance over the last 50 steps) is well below "
              "RISE's and DOBC's on large", "Fig. 6",
              lambda v: _pairs(v, "large", [("dobnet_n64", "rise"), ("dobnet_n64", "dobc")], radius, True, 3)),
        Claim("V.C", "DOB-Net n=64's converged region is well below A2C's on large", "Fig. 6",
              lambda v: _pairs(v, "large", [("dobnet_n64", "a2c")], radius, True, 3)),
        Claim("V.C", "DOB-Net n=64 stays within about half a metre once converged on large (rule: R at most the "
              "paper's value)", "R = 0.493 m",
              lambda v: _threshold(v, "large", "dobnet_n64", radius, 0.493, False, 3, "m")),
        Claim("V.C", "An obvious gap in R remains between DOB-Net and the oracle (rule: DOB-Net's R above 1.5 x the "
              "oracle's)", "Fig. 6g",
              lambda v: _gap(v, "large", "dobnet_n64", "trajopt", radius, 1.5)),
        Claim("V.D", "On the collected disturbances DOB-Net n=64 beats RISE and DOBC (second half; models trained "
              "on large)", "Fig. 7",
              lambda v: _pairs(v, "collected", [("dobnet_n64", "rise"), ("dobnet_n64", "dobc")], d_late, True, 3)),
        Claim("V.D", "On the collected disturbances DOB-Net n=64 beats every other learned method", "Fig. 7",
              lambda v: _pairs(v, "collected", [("dobnet_n64", m) for m in LEARNED if m != "dobnet_n64"], d_late,
                               True, 3)),
        Claim("V.D", "Every method's converged region grows on the collected disturbances against large",
              "Fig. 8 vs 6",
              lambda v: _each(v, ("collected",), PAPER_CAUSAL,
                              lambda s, m: _self_compare(v, m, ("large", radius), ("collected", radius), 3)),
              COLLECTED_CAVEAT),
        Claim("V.D", "DOB-Net n=64's gap to the oracle widens on the collected disturbances (ratio above large's)",
              "187 % -> 265 %",
              lambda v: _each(v, ("collected",), ("dobnet_n64",),
                              lambda s, m: _self_compare(v, m, ("large", ratio), ("collected", ratio), 0, "%")),
              COLLECTED_CAVEAT),
    ]


def _both(view: dict, judge: Callable[[str], Outcome]) -> Outcome:
    """One claim on small and large: reproduced only if on both; a comparable part that fails decides before a
    part that is not comparable."""
    outs = {s: judge(s) for s in ("small", "large")}
    rank = {"reproduced": 0, "not comparable": 1, "not reproduced": 2}
    worst = max(outs.values(), key=lambda o: rank[o.verdict])
    reasons = "; ".join(f"{s}: {o.reason}" for s, o in outs.items() if o.reason)
    return Outcome("<br>".join(f"{s}: {o.measured}" for s, o in outs.items()), worst.verdict, reasons)


def _close_rewards(view: dict, scenario: str, methods: Sequence[str], tolerance: float) -> Outcome:
    scores = {m: t for m in methods if (t := _training(view, scenario, m))}
    if len(scores) < len(methods):
        return Outcome("-", "not comparable", "not measured: " + ", ".join(LABELS[m] for m in methods
                                                                            if m not in scores))
    kinds = {kind for _, kind in scores.values()}
    if len(kinds) > 1:
        return Outcome("-", "not comparable", "different training scores (RL return, clone distance)")
    kind = kinds.pop()
    meds = {m: statistics.median(v) for m, (v, _) in scores.items()}
    text = ", ".join(f"{LABELS[m]} {v:.{TRAINING_DIGITS[kind]}f}{TRAINING_UNITS[kind]}" for m, v in meds.items())
    if kind == "distance":
        text = f"({TRAINING_SCORE}) {text}"
    why = _budget_reason(view, scenario, list(methods))
    if why:
        return Outcome(text, "not comparable", why)
    centre = statistics.median(meds.values())
    width = (max(meds.values()) - min(meds.values())) / max(abs(centre), 1e-9)
    text += f" (range {100 * width:.0f} % of the median)"
    return Outcome(text, "reproduced") if width <= tolerance else Outcome(
        text, "not reproduced", f"range above {100 * tolerance:.0f} %")


def _gap(view: dict, scenario: str, method: str, oracle: str, get: Callable[[Mapping], float], factor: float
         ) -> Outcome:
    a, o = _vals(view, scenario, method, get), _vals(view, scenario, oracle, get)
    if a is None or o is None:
        return Outcome("-", "not comparable", "not measured")
    text = f"{LABELS[method]} {_short(a, 3)} vs {LABELS[oracle]} {_short(o, 3)} m"
    if min(a) > factor * max(o):
        return Outcome(text, "reproduced")
    return Outcome(text, "not reproduced", f"not above {factor:g} x the oracle's for every seed")


def claims_markdown(view: dict) -> str:
    """The section "the paper's claims, one by one": claim, the paper's number, ours, verdict and reason."""
    rows = []
    for i, claim in enumerate(claims(), 1):
        out = claim.judge(view)
        if claim.caveat and out.verdict == "not reproduced":
            out = Outcome(out.measured, out.verdict, f"{out.reason}; {claim.caveat}")
        rows.append(f"| {i} | {claim.section} | {claim.text} | {claim.paper} | {out.measured} | **{out.verdict}** | "
                    f"{out.reason or '-'} |")
    counts = {v: sum(f"**{v}**" in r for r in rows) for v in ("reproduced", "not reproduced", "not comparable")}
    return "\n".join([
        "| # | section | claim (paraphrased) | paper | ours | verdict | reason |",
        "|---|---|---|---|---|---|---|", *rows, "",
        "Totals: " + ", ".join(f"{n} {v}" for v, n in counts.items()) + ".",
    ])


TRAINING_SCORE = f"clones: the student's training-episode distance 101-200, last {TRAINING_ROUNDS} DAgger rounds"

RULES = f"""Verdict rule. A claim that one method beats another holds when the first one's median over seeds is
better and the seeds' min-max ranges do not overlap (with one seed per method: when its value is better); the
medians in the claimed order with overlapping ranges count as a tie, **not reproduced**. A claim over several pairs
or both scenarios is **reproduced** only if every part holds, and **not reproduced** if a comparable part fails. A claim that ranks learned models against each other
(training reward, or distances of two learned methods) is **not comparable** when those models were trained with
different recipes or budgets (frames, algorithm, environments, warm start, read from each checkpoint): the ranking
would measure the budgets. Claims against RISE, DOBC or the oracle, and claims about one method on two scenarios,
need no equal budgets. A threshold claim (a ratio, a radius) holds when every seed is on the claimed side. Claims on
`collected` use this project's measured ocean records, not the paper's tank record (not public). The training
reward of the section V.B claims is the mean return of the last training episodes for a model trained by RL; a clone
without RL frames (the default recipe) has no training return, and its counterpart is its DAgger student's median
distance 101-200 on its own training episodes, the mean over the last {TRAINING_ROUNDS} rounds (lower is better);
neither reads the evaluation episodes."""


def view_from_folders(metrics_dirs: Mapping[str, Path], training: Mapping[str, Mapping[str, list[dict]]],
                      methods: Iterable[str], source: str) -> dict:
    """A view from per-scenario folders of per-method metrics JSONs: `{method}.json` (one run) or
    `{method}-s{seed}.json` (one per seed; these win where both exist)."""
    metrics: dict[str, dict[str, list[dict]]] = {}
    for scenario, folder in metrics_dirs.items():
        for m in methods:
            seeds = sorted(Path(folder).glob(f"{m}-s*.json"), key=lambda p: int(p.stem.rpartition("-s")[2]))
            files = seeds or [p for p in [Path(folder) / f"{m}.json"] if p.is_file()]
            if files:
                metrics.setdefault(scenario, {})[m] = [json.loads(p.read_text()) for p in files]
    single = all(len(v) <= 1 for per in metrics.values() for m, v in per.items() if m in LEARNED)
    return {"metrics": metrics, "training": {s: dict(v) for s, v in training.items()}, "source": source,
            "single_seed": single}


def recipe_signature(cfg: Mapping[str, Any], frames: int, warm: Any) -> str:
    """What makes two training runs comparable, from a checkpoint's config: algorithm, frames, environments and
    whether it started from a clone (train.warm_start / warm_start_from). Old checkpoints predate
    train.algorithm: they trained with A2C."""
    train = cfg.get("train", {})
    warm_start = bool(warm) or bool(train.get("warm_start")) or bool(train.get("warm_start_from"))
    # the default recipe: the clone is the final policy. Also when the RL frames after it fed only the first
    # train.warm_start_critic_updates updates, which train the critic alone: the actor is still the clone's
    critic_only = (int(train.get("warm_start_critic_updates", 0)) * int(train.get("frames_per_env", 0))
                   * int(cfg.get("env", {}).get("num_envs") or 0))
    if warm_start and not train.get("warm_start_from") and frames <= critic_only:
        warm = warm or {}
        return (f"DAgger clone of {warm.get('teacher', train.get('warm_start'))} "
                f"({warm.get('rounds', train.get('warm_start_rounds'))} rounds + "
                f"{warm.get('polish_epochs', train.get('warm_start_polish_epochs', 0))} polish epochs) x "
                f"{cfg.get('env', {}).get('num_envs')} envs, no RL")
    return (f"{str(train.get('algorithm', 'a2c')).upper()} {frames / 1e6:.3g} M frames x "
            f"{cfg.get('env', {}).get('num_envs')} envs" + (" after a warm start" if warm_start else ""))
