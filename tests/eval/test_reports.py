"""How the evaluation reports print: the paper's column once per controller family, and
cells with no successful swing as "- (n=0)" instead of "nan [nan, nan]"."""

from __future__ import annotations

import numpy as np

from brachx.jobs import eval as eval_job
from brachx.jobs import table1
from brachx.utils.stats import EMPTY, fmt_mean, fmt_rate, mean_ci, wilson


def _cell(k: int, n: int) -> dict:
    """A cell as :func:`brachx.eval.rollouts.summarize` writes it: k of n swings successful."""
    energy = np.full(k, 24.0)
    return {
        "swing_success": wilson(k, n),
        "episode_success": wilson(k, n),
        "energy_J": mean_ci(energy),
        "energy_elbow_J": mean_ci(energy / 2),
        "u2_N2m2s": mean_ci(energy * 3),
        "cycle_time_s": mean_ci(np.full(k, 2.8)),
        "peak_torque_Nm": mean_ci(np.full(k, 5.0)),
        "faults": 0,
        "causes": {"slipped": n - k},
    }


def test_empty_samples_print_a_dash_with_their_n():
    assert fmt_mean(mean_ci(np.array([]))) == EMPTY == "- (n=0)"
    assert fmt_rate(wilson(0, 0)) == EMPTY
    assert fmt_rate(wilson(0, 8)).startswith("0.0% [0.0, ")  # no success is still a rate
    row = eval_job._row("pd", 2.0, _cell(0, 8))
    assert "nan" not in row and row.count(EMPTY) == 4  # energies, u^2, cycle time


def test_table1_prints_the_papers_column_once_per_family():
    ctrls = ["pd", "gail", "pd_nominal", "gail@runs/a/policy", "gail@runs/b"]
    results = {
        c: {"cells": {"in_distribution": _cell(7, 8), "recovery_2x": _cell(0, 8)},
            "compute_s": 1e-3}
        for c in ctrls
    }  # fmt: skip
    text = table1.render(results, [2.0], 8)
    head = [h.strip() for h in text.splitlines()[0].strip("|").split("|")]
    assert head == [
        "metric (per swing)",
        "PD (re-planned) (ours)", "PD (nominal plan) (ours)", "PD (paper)",
        "GAIL (ours)", "GAIL (a) (ours)", "GAIL (b) (ours)", "GAIL (paper)",
    ]  # fmt: skip
    row = next(r for r in text.splitlines() if r.startswith("| grasp success, in distribution"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[3] == "100%" and cells[7] == "58%"  # the paper's PD and GAIL rates
    assert cells[1] == fmt_rate(wilson(7, 8))
    assert "nan" not in text
