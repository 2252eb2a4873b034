"""Jobs: one module per config job, each with ``validate(config)`` (one-line
:class:`~brachx.utils.errors.InputError` on bad input, before anything runs) and
``run(config, workdir) -> metrics``.

=================  ==========================  ============================================
job                config                      module
=================  ==========================  ============================================
``experts``        ``configs/experts.py``      :mod:`brachx.jobs.experts`
``grasp``          ``configs/grasp.py``        :mod:`brachx.jobs.grasp`
``gail``           ``configs/gail.py``         :mod:`brachx.jobs.gail`
``gail_finetune``  ``configs/gail_finetune.py`` :mod:`brachx.jobs.gail_finetune`
``eval``           ``configs/eval.py``         :mod:`brachx.jobs.eval`
``table1``         ``configs/table1.py``       :mod:`brachx.jobs.table1`
``course``         ``configs/course.py``       :mod:`brachx.jobs.course`
``ablation``       ``configs/ablation.py``     :mod:`brachx.jobs.ablation`
``pipeline``       ``configs/pipeline.py``     :mod:`brachx.jobs.pipeline`
=================  ==========================  ============================================

Modules are imported when a job is asked for, so that a command line can reject bad input
without loading JAX and MuJoCo first.
"""

from __future__ import annotations

import importlib
from types import ModuleType

# job name -> the module that runs it
JOBS: dict[str, str] = {
    name: f"brachx.jobs.{name}"
    for name in (
        "experts",
        "grasp",
        "gail",
        "gail_finetune",
        "eval",
        "table1",
        "course",
        "ablation",
        "pipeline",
    )
}
EVALUATION_JOBS = ("eval", "table1", "course")  # the jobs of eval.py; train.py runs any


def job_module(name: str) -> ModuleType:
    """The module of job ``name`` (a key of :data:`JOBS`)."""
    return importlib.import_module(JOBS[name])
