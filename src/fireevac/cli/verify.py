"""``fireevac verify``: the verification tests of ISO 20414, NIST TN 1822 and RiMEA that apply to the model."""

from __future__ import annotations

import argparse
import sys

EXIT_FAILED = 1
"""Exit status when a test fails (0: all passed; 2: a user mistake, as for every command)."""


def add_verify_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fireevac verify``."""
    parser.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="also write DIR/results.json (every test's id, standard, criterion, measured values, passed), "
        "DIR/report.md (the table, the clauses that do not apply and why, the figures) and the figures (PNG); "
        "DIR is replaced whole at the end and must be missing, empty or an earlier verify's output "
        "(default: print the table only)",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="fewer episodes per test (the suite of the default test run); the criteria are the same",
    )
    parser.add_argument(
        "--only",
        default="",
        metavar="ID[,ID...]",
        help="run only these tests, by id (e.g. RiMEA-1,NIST-4.1; default: all)",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run_verify(args: argparse.Namespace) -> int:
    """Run the suite, print one line per test and, with ``--out``, write the report; exit 0 if every
    test passed, :data:`EXIT_FAILED` if one failed."""
    from tqdm import tqdm

    from fireevac.atomic import check_out_folder
    from fireevac.cliutil import UsageError
    from fireevac.verify import TESTS, run_suite, write_report
    from fireevac.verify.report import OUT_FILES

    known = [t.id for t in TESTS]
    only = tuple(s.strip() for s in args.only.split(",") if s.strip())
    unknown = [s for s in only if s not in known]
    if unknown:
        raise UsageError(f"--only: unknown test {unknown[0]!r}; the tests are {', '.join(known)}")
    if args.out is not None:  # a bad output folder fails before any episode runs
        check_out_folder(args.out, OUT_FILES, command="verify",
                         advice="choose a new folder", hidden_ok=True, error=UsageError)  # fmt: skip
    total = sum(t.episodes[1 if args.quick else 0] for t in TESTS if not only or t.id in only)
    bar = tqdm(total=total, desc="verify", unit="episode", file=sys.stderr,
               disable=True if args.no_progress else None, leave=False, dynamic_ncols=True)  # fmt: skip
    try:
        results, ctx = run_suite(quick=args.quick, progress=bar.update, only=only)
    finally:
        bar.close()
    for r in results["tests"]:
        print(f"{'pass' if r['passed'] else 'FAIL'}  {r['id']:<17} {r['title']}")
    n_pass = sum(r["passed"] for r in results["tests"])
    print(f"verify: {n_pass} of {len(results['tests'])} tests passed; {len(results['not_applicable'])} clauses "
          "do not apply (report.md lists them)")  # fmt: skip
    if args.out is not None:
        for path in write_report(args.out, results, ctx, error=UsageError):
            print(f"wrote {path}")
    return 0 if results["passed"] else EXIT_FAILED
