"""``rhsim audit RUN_DIR``: re-verify every certified step of a recorded run
(:func:`scripts.audit.audit_run`); exit 1 when a certified step fails."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "audit", help="re-verify every certified step of a recorded run",
        description="Rebuild each step's window from a run directory (summary.json, "
        "trajectory.csv, certificates.jsonl) and re-check the applied input's certificate "
        "exactly with synth.exact.verify, independently of the run. Exit 1 if a certified "
        "step fails.")
    p.add_argument("dir", metavar="RUN_DIR", help="a run directory written by `rhsim run`")
    p.set_defaults(func=cmd_audit)


def cmd_audit(args) -> int:
    from scripts.audit import audit_run

    report = audit_run(args.dir)
    status = "PASSED" if report.ok else "FAILED"
    print(f"rhsim audit {args.dir}: {status}")
    print("\n".join(report.lines()))
    return 0 if report.ok else 1
