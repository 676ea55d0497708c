"""Controller comparison with a reachability bound and robustness scenarios.

>>> from momentctl import tasks
>>> from momentctl.compare import compare, ZeroController, CentroidController
>>> res = compare(tasks.get("circle-to-circle"), [ZeroController(), CentroidController()],
...               n_eval=2000, seeds=(0,), w2_n=300)            # doctest: +SKIP
>>> res.aggregate()                                               # doctest: +SKIP

Modules: :mod:`~momentctl.compare.core` (protocol, :func:`compare`),
:mod:`~momentctl.compare.builtin` (built-in controllers), :mod:`~momentctl.compare.bound`
(reachability bound), :mod:`~momentctl.compare.scenarios` (robustness scenarios),
:mod:`~momentctl.compare.figures` (matplotlib figures; imports matplotlib on use),
:mod:`~momentctl.compare.verdict` (reachability and quality verdicts before and after a solve),
:mod:`~momentctl.compare.executors` (serial / processes / Ray jobs), :mod:`~momentctl.compare.storage`
(one controls archive per comparison, resumable jobs).
Heavy dependencies (cvxpy, casadi, torch, matplotlib) are imported inside functions only.
"""

from . import executors, figures, scenarios, storage
from .bound import (
    BoundNotApplicableError,
    BoundResult,
    CovarianceCheck,
    Quantization,
    ReachabilityWarning,
    covariance_check,
    gelbrich_bound,
    quantize,
    reachability_bound,
)
from .builtin import (
    APG,
    PPO,
    AdaptiveMPC,
    CentroidController,
    CentroidPolicy,
    EnsembleSteering,
    OCPController,
    OCPOracle,
    ZeroController,
)
from .core import (
    COLUMNS,
    METRIC_COLUMNS,
    ComparisonResult,
    Controller,
    FunctionController,
    Prepared,
    Rollout,
    as_controller,
    compare,
)
from .executors import Executor, JobError, ProcessExecutor, RayExecutor, SerialExecutor, make_executor
from .scenarios import NOMINAL, Scenario, default_scenarios
from .storage import load_controls, save_controls
from .verdict import Verdict, VerdictReport, comparison_verdicts, report_verdicts, solution_verdict, task_verdict

__all__ = [
    "compare",
    "ComparisonResult",
    "Rollout",
    "Controller",
    "Prepared",
    "FunctionController",
    "as_controller",
    "COLUMNS",
    "METRIC_COLUMNS",
    "ZeroController",
    "CentroidController",
    "CentroidPolicy",
    "OCPController",
    "OCPOracle",
    "PPO",
    "AdaptiveMPC",
    "EnsembleSteering",
    "APG",
    "reachability_bound",
    "BoundResult",
    "BoundNotApplicableError",
    "ReachabilityWarning",
    "covariance_check",
    "CovarianceCheck",
    "gelbrich_bound",
    "quantize",
    "Quantization",
    "Scenario",
    "NOMINAL",
    "default_scenarios",
    "scenarios",
    "figures",
    "Executor",
    "SerialExecutor",
    "ProcessExecutor",
    "RayExecutor",
    "JobError",
    "make_executor",
    "executors",
    "load_controls",
    "save_controls",
    "storage",
    "Verdict",
    "VerdictReport",
    "task_verdict",
    "solution_verdict",
    "comparison_verdicts",
    "report_verdicts",
]
