"""GTSAM's own fixed-lag smoother tests, run unchanged with ``gtsam.BatchFixedLagSmoother`` replaced.

The test modules are loaded at test time from the installed wheel
(``Path(gtsam.__file__).parent / "tests"``), never from a copy: ``gtsam.BatchFixedLagSmoother``
(and, for the accessor tests written for it, ``gtsam.IncrementalFixedLagSmoother``) is
monkeypatched to :class:`fejgraph.fixed_lag.FixedLagSmoother` with the variant under test,
and the modules' ``unittest.TestCase`` classes run through ``unittest.TestLoader``.

- ``test_FixedLagSmootherExample.py``: GTSAM's Pose2 example (lag 2 s, two odometry
  factors per step, estimates against the C++ example's ground truth to 1e-4); all of it.
- ``test_FixedLagSmootherAccessors.py``: every test of ``TestBatchFixedLagSmootherAccessors``
  (``getLinearizationPoint``, ``getOrdering``, ``getDelta``) and ``TestFixedLagSmootherResult``
  (``getIterations``, ``getIntermediateSteps``); of ``TestIncrementalFixedLagSmootherAccessors``
  the two public ones (``test_linearization_point``, ``test_delta``). Skipped, as internals:
  ``test_linearization_point_matches_isam2`` and ``test_delta_matches_isam2``, which compare
  against ``getISAM2()``, the iSAM2 object inside GTSAM's incremental smoother (there is none
  in ours).
- ``test_TargetedEstimate.py``: the incremental and batch fixed-lag classes (scalar ``Double``,
  ``NavState``, ``ConstantBias`` keys); skipped: ``test_matches_isam2_directly`` (``getISAM2()``).
- ``test_Values.py``: ``TestCalculateEstimateForKeys`` on both fixed-lag smoothers.
"""
from __future__ import annotations

import functools
import importlib.util
import io
import unittest
from pathlib import Path

import gtsam
import pytest

from fejgraph.fixed_lag import FixedLagSmoother
from fejgraph.variants import Variant

GTSAM_TESTS = Path(gtsam.__file__).parent / "tests"
INTERNAL = {"test_linearization_point_matches_isam2": "compares with getISAM2(), the iSAM2 inside GTSAM's class",
            "test_delta_matches_isam2": "compares with getISAM2(), the iSAM2 inside GTSAM's class",
            "test_matches_isam2_directly": "compares with getISAM2(), the iSAM2 inside GTSAM's class"}
VARIANTS = [Variant.FEJ, Variant.STANDARD, Variant.FIXED, Variant.BATCH, Variant.LOCK_BATCH]


def load_installed(name: str):
    path = GTSAM_TESTS / name
    if not path.exists():
        pytest.skip(f"{path} is not in the installed gtsam wheel")
    spec = importlib.util.spec_from_file_location(f"gtsam_installed_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run_cases(cases, skip=()) -> tuple[unittest.TestResult, str, list[str]]:
    loader = unittest.TestLoader()
    suite, names = unittest.TestSuite(), []
    for case in cases:
        for name in loader.getTestCaseNames(case):
            if name not in skip:
                suite.addTest(case(name))
                names.append(f"{case.__name__}.{name}")
    out = io.StringIO()
    result = unittest.TextTestRunner(stream=out, verbosity=2).run(suite)
    return result, out.getvalue(), names


@pytest.fixture(params=VARIANTS, ids=lambda v: v.value)
def replaced(request, monkeypatch):
    """gtsam.BatchFixedLagSmoother (and IncrementalFixedLagSmoother) -> FixedLagSmoother(variant=...)."""
    cls = functools.partial(FixedLagSmoother, variant=request.param)
    monkeypatch.setattr(gtsam, "BatchFixedLagSmoother", cls)
    monkeypatch.setattr(gtsam, "IncrementalFixedLagSmoother", cls)
    return request.param


def test_fixed_lag_smoother_example(replaced):
    module = load_installed("test_FixedLagSmootherExample.py")
    result, log, names = run_cases([module.TestFixedLagSmootherExample])
    assert names == ["TestFixedLagSmootherExample.test_FixedLagSmootherExample"]
    assert result.testsRun == 1 and result.wasSuccessful(), log


def test_fixed_lag_smoother_accessors(replaced):
    module = load_installed("test_FixedLagSmootherAccessors.py")
    cases = [module.TestBatchFixedLagSmootherAccessors, module.TestFixedLagSmootherResult,
             module.TestIncrementalFixedLagSmootherAccessors]
    result, log, names = run_cases(cases, skip=INTERNAL)
    assert len(names) == 6, names   # 3 batch accessors, the result test, 2 public incremental accessors
    assert result.testsRun == 6 and result.wasSuccessful(), log
    skipped = {n for c in cases for n in unittest.TestLoader().getTestCaseNames(c)} & set(INTERNAL)
    assert skipped == {"test_linearization_point_matches_isam2", "test_delta_matches_isam2"}  # they still exist


def test_replacement_reaches_our_class(replaced, monkeypatch):
    """The tests above ran our class: the monkeypatched name builds a FixedLagSmoother."""
    smoother = gtsam.BatchFixedLagSmoother(2.0)
    assert isinstance(smoother, FixedLagSmoother) and smoother.variant is replaced
    if replaced is Variant.LOCK_BATCH:   # delegates to GTSAM's own class, captured before the patch
        assert type(smoother.smoother).__name__ == "BatchFixedLagSmoother"


def test_targeted_estimate(replaced):
    """test_TargetedEstimate.py: the fixed-lag classes (scalar, NavState, ConstantBias), both smoothers swapped."""
    module = load_installed("test_TargetedEstimate.py")
    cases = [module.TestIncrementalFixedLagSmootherTargetedEstimate, module.TestBatchFixedLagSmootherTargetedEstimate]
    result, log, names = run_cases(cases, skip=INTERNAL)
    assert len(names) == 4, names
    assert "test_matches_isam2_directly" in unittest.TestLoader().getTestCaseNames(cases[0])  # the one left out
    assert result.testsRun == 4 and result.wasSuccessful(), log


def test_values_fixed_lag_parts(replaced):
    """test_Values.py: calculateEstimate(keys) on both fixed-lag smoothers, swapped."""
    module = load_installed("test_Values.py")
    case = module.TestCalculateEstimateForKeys
    loader = unittest.TestLoader()
    suite = unittest.TestSuite([case(n) for n in ("test_incremental_fixed_lag_smoother", "test_batch_fixed_lag_smoother")])
    out = io.StringIO()
    result = unittest.TextTestRunner(stream=out, verbosity=2).run(suite)
    assert result.testsRun == 2 and result.wasSuccessful(), out.getvalue()
    assert {"test_incremental_fixed_lag_smoother", "test_batch_fixed_lag_smoother"} <= set(loader.getTestCaseNames(case))
