"""``rhsim audit RUN_DIR``: re-check a recorded run from its files alone
(:func:`scripts.audit.audit_run`: every transition against the model, every certificate, the
outcome re-derived, the settings against the bundled scenario's).

Exit status: 0 when every check holds (PASSED), 1 when one fails (FAILED, each failure on its
own line), 2 when the input is refused (no such directory, a missing or extra file, a
malformed line or number: one line naming the file and what is wrong).
"""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "audit", help="re-check a recorded run: every transition, certificate and outcome",
        description="Re-check a run directory (summary.json, trajectory.csv, "
        "certificates.jsonl) from its files alone: every recorded transition against the "
        "exact model (tolerance 1e-9 (1 + |x|)), every w in W and u in U, the assumption on "
        "the recorded trace, every certified step's proof exactly with synth.exact, every "
        "fallback's safe action, and the outcome (collision, minimum gap, robustness, "
        "verdict counts) re-derived and compared with summary.json. Settings that differ "
        "from the bundled scenario of the same name are listed. Exit 0: passed; 1: a check "
        "failed; 2: unreadable, missing or extra files.")
    p.add_argument("dir", metavar="RUN_DIR", help="a run directory written by `rhsim run`")
    p.add_argument("--strict", action="store_true",
                   help="also fail when the recorded spec, eps, sets, horizon or model differ "
                   "from the bundled scenario of the same name")
    p.set_defaults(func=cmd_audit)


def cmd_audit(args) -> int:
    from scripts.audit import audit_run

    report = audit_run(args.dir, strict=args.strict)
    status = "PASSED" if report.ok else "FAILED"
    print(f"rhsim audit {args.dir}: {status}")
    print("\n".join(report.lines()))
    return 0 if report.ok else 1
