"""Progress lines of jobs whose stages are sized as they start."""

from __future__ import annotations

import io

from brachx.utils.progress import Stages


def test_each_stage_counts_its_own_units_under_its_label(capsys):
    """Off a terminal each stage prints a line per update with its label, its own count
    and total; a new stage starts its count at zero; disabled stages print nothing."""
    with Stages("plan", "pd 0x plans", stream=io.StringIO()) as stages:
        tick = stages.stage("", 4)
        tick(2)
        tick(2)
        tick = stages.stage("retry, straight-line start", 3)
        tick(3)
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split(" | ")[0] for ln in lines] == [
        "pd 0x plans: plan 2/4 done",
        "pd 0x plans: plan 4/4 done",
        "pd 0x plans: retry, straight-line start: plan 3/3 done",
    ]
    assert "left" in lines[0] and "left" not in lines[1]
    with Stages("plan", "quiet", enabled=False) as stages:
        stages.stage("a", 2)(2)
    assert capsys.readouterr().out == ""
