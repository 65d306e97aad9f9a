"""The ablation's paired test (sewb_drake/app/ablation.py): each step against the one
before, trial by trial on the same seeds."""

import math

import pytest

from sewb_drake.app.ablation import changes_markdown, mcnemar_p, paired_changes


def test_mcnemar_p_is_the_exact_binomial_tail_of_the_discordant_pairs():
    # 4 against 9 discordant: 2 * P(X <= 4), X ~ Bin(13, 1/2) = 2 * 1093 / 8192
    assert mcnemar_p(4, 9) == pytest.approx(2 * 1093 / 8192)
    assert mcnemar_p(9, 4) == mcnemar_p(4, 9)  # two-sided
    assert mcnemar_p(0, 10) == pytest.approx(2 / 1024)
    assert mcnemar_p(0, 0) == 1.0 and mcnemar_p(3, 3) == 1.0  # capped at 1
    # the tail sums to the binomial's over all of its lower half
    assert mcnemar_p(2, 5) == pytest.approx(2 * sum(math.comb(7, k) for k in range(3)) / 128)
    with pytest.raises(ValueError, match=r"\(-1, 2\)"):
        mcnemar_p(-1, 2)


def _rows(step, hits, successes, trials=10):
    return [{"controller": step, "trial": k, "collisions": int(k in hits),
             "success": k in successes} for k in range(trials)]


def test_paired_changes_count_the_trials_where_the_steps_differ():
    rows = (_rows("a", hits={0, 1, 2, 3, 4, 5, 6, 7, 8, 9}, successes=set())
            + _rows("b", hits={0, 1}, successes={5})
            + _rows("c", hits={2, 3}, successes={5}))
    changes = {(c["step"], c["outcome"]): c for c in paired_changes(rows, ["a", "b", "c"])}
    hit_b = changes[("b", "hit")]
    assert (hit_b["before"], hit_b["after"], hit_b["lost"], hit_b["gained"]) == (10, 2, 8, 0)
    assert hit_b["p"] == pytest.approx(2 / 256) and hit_b["trials"] == 10
    # the same count of runs hit, but other trials: 2 lost, 2 gained, p = 1
    hit_c = changes[("c", "hit")]
    assert (hit_c["before"], hit_c["after"], hit_c["lost"], hit_c["gained"]) == (2, 2, 2, 2)
    assert hit_c["p"] == 1.0
    assert changes[("b", "success")]["gained"] == 1 and changes[("c", "success")]["p"] == 1.0


def test_a_trial_that_crashed_in_either_step_is_left_out_of_its_pair():
    rows = _rows("a", hits={0}, successes=set(), trials=3) + _rows("b", hits=set(),
                                                                     successes=set(), trials=3)
    rows[0]["error"] = "Traceback ..."  # step a's trial 0: no outcome to compare
    hit = paired_changes(rows, ["a", "b"])[0]
    assert (hit["trials"], hit["before"], hit["lost"]) == (2, 0, 0)


def test_the_table_bolds_the_steps_that_change_an_outcome_beyond_chance():
    rows = (_rows("a", hits=set(range(10)), successes=set())
            + _rows("b", hits={0, 1}, successes=set()))
    table = changes_markdown(rows, ["a", "b"])
    assert "| b | **10 → 2 (−8 / +0), p = 0.0078** | 0 → 0 (−0 / +0), p = 1 |" in table
    assert "McNemar" in table
