"""What each ablation step changes beyond chance: a paired test on the same seeds.

Every step of ``sewb ablate`` runs the same trials (the same seeds), so step k and step
k - 1 can be compared trial by trial. For a yes/no outcome (the run collided; the run
reached its goal) the trials where the two steps agree say nothing about the step; the
ones where they differ are the evidence: b trials where only the step before had the
outcome, c where only this step has it. Under "the step changes nothing" each of the
b + c discordant trials is as likely to go either way, so b ~ Binomial(b + c, 1/2), and
the exact two-sided p-value (McNemar's exact test) is

    p = min(1, 2 P(X <= min(b, c))),  X ~ Binomial(b + c, 1/2).

A step whose p is below ALPHA on a metric "changes it"; 5 runs hit against 10 of 100 on
the same seeds, with 4 and 9 discordant, is p = 0.27: within chance. The test is per
step and per metric, not corrected for the number of steps (16 steps at 0.05 would give
about one false "changes" among steps that change nothing), so the table says p itself.
"""

from __future__ import annotations

import math
import typing

from sewb_drake.app.bench import collided

ALPHA = 0.05  # a step's p below this: it changes the metric (not corrected for the steps)

# The yes/no outcomes compared: (key, what the table calls it, the row's value); the
# bench's own definitions (summary's "runs_with_collision" and "successes")
OUTCOMES: tuple[tuple[str, str, typing.Callable[[dict], bool]], ...] = (
    ("hit", "runs with collision", collided),
    ("success", "success", lambda r: bool(r.get("success"))),
)


def mcnemar_p(b: int, c: int) -> float:
    """The exact two-sided p-value of b against c discordant pairs (module docstring)."""
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts ({b}, {c}): expected two counts >= 0")
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(b, c) + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def paired_changes(rows: typing.Sequence[dict], steps: typing.Sequence[str]) -> list[dict]:
    """Per step after the first, per outcome of OUTCOMES: {"step", "outcome", "before",
    "after" (trials with the outcome, over the trials both steps ran without an error),
    "lost", "gained" (the discordant trials: the outcome before only, now only), "p",
    "trials"}. ``rows``: the bench's rows (``controller``, ``trial`` and the outcomes'
    columns); ``steps``: the row names in order."""
    by_step: dict[str, dict[int, dict]] = {s: {} for s in steps}
    for r in rows:
        if r.get("controller") in by_step and not r.get("error"):
            by_step[r["controller"]][int(r["trial"])] = r
    out = []
    for prev, step in zip(steps, steps[1:], strict=False):
        both = sorted(set(by_step[prev]) & set(by_step[step]))
        for name, _, has in OUTCOMES:
            was = [has(by_step[prev][k]) for k in both]
            now = [has(by_step[step][k]) for k in both]
            lost = sum(1 for a, b in zip(was, now, strict=True) if a and not b)
            gained = sum(1 for a, b in zip(was, now, strict=True) if b and not a)
            out.append({"step": step, "outcome": name, "before": sum(was), "after": sum(now),
                        "lost": lost, "gained": gained, "p": mcnemar_p(lost, gained),
                        "trials": len(both)})
    return out


def changes_markdown(rows: typing.Sequence[dict], steps: typing.Sequence[str]) -> str:
    """The table of :func:`paired_changes`: a row per step, for each outcome the count
    before -> after, the discordant trials (-lost / +gained) and p, in bold where p <
    ALPHA."""
    changes = {(c["step"], c["outcome"]): c for c in paired_changes(rows, steps)}
    head = " | ".join(f"{label}: before → after (−lost / +gained), p"
                      for _, label, _ in OUTCOMES)
    lines = [f"| Step | {head} |", "|---|" + "---|" * len(OUTCOMES)]
    for step in steps[1:]:
        cells = []
        for name, _, _ in OUTCOMES:
            c = changes[(step, name)]
            cell = (f"{c['before']} → {c['after']} (−{c['lost']} / +{c['gained']}), "
                    f"p = {c['p']:.2g}")
            cells.append(f"**{cell}**" if c["p"] < ALPHA else cell)
        lines.append(f"| {step} | " + " | ".join(cells) + " |")
    lines += ["", "Each step against the one before, trial by trial on the same seeds: the "
              "trials where only the step before had the outcome (lost) and where only this "
              f"step has it (gained); p is McNemar's exact test on them, in bold below "
              f"{ALPHA} (not corrected for the number of steps; sewb_drake/app/ablation.py).",
              ""]
    return "\n".join(lines) + "\n"
