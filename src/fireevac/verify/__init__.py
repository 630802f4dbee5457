"""Verification and validation: the tests of ISO 20414, NIST TN 1822 and RiMEA that apply to this model.

- :mod:`fireevac.verify.registry`: :class:`VerifyTest` (id, standard and clause, what it checks, the
  criterion, a measure and a judge), :data:`TESTS`, and :data:`NOT_APPLICABLE` with the reasons;
- :mod:`fireevac.verify.cases`: the tests, each on a purpose-built map of ``data/verify/`` or the
  default city;
- :mod:`fireevac.verify.episodes`: episodes of the evacuee without rescuers with every step kept;
- :mod:`fireevac.verify.report`: the suite's run, ``results.json`` and ``report.md``.

``fireevac verify`` runs it (docs/verification.md).
"""

from fireevac.verify import cases  # noqa: F401 (registers the tests)
from fireevac.verify.registry import NOT_APPLICABLE, TESTS, Context, VerifyTest, run_test
from fireevac.verify.report import run_suite, write_report

__all__ = ["NOT_APPLICABLE", "TESTS", "Context", "VerifyTest", "run_suite", "run_test", "write_report"]
