"""`cvnlc recheck CERT`: re-derive a run's claim independently (``cvnl_lang.verify.check``).

CERT is a run directory or its certificate.json: the checker re-derives every level of the
certified region from the answers by the paper's propositions and re-checks each answer it uses
with arb ball arithmetic; of a refuted run it re-derives the refutation (the exact linearisation
of the model and an eigenvalue proved in Re > 0). A ``cvnl.recheck/1`` bundle
(``cvnl_lang.verify.arb.bundle``) holds leaf certificates only: each is re-checked on its own.
Exit 0 when everything is re-derived, 1 when something is rejected (the first failing step is
named), 3 when the file is unreadable.
"""
from __future__ import annotations

import json
import sys

from cvnl_lang.diagnostics import Diagnostic, ModelError

HELP = "re-check a certificate independently (arb ball arithmetic)"


def add_arguments(parser) -> None:
    parser.add_argument("cert", help="a verification output directory, its certificate.json, or a cvnl.recheck/1 bundle")
    parser.add_argument("--json", action="store_true", help="print the per-obligation details as JSON")
    parser.add_argument("--jobs", type=int, default=None,
                        help="worker processes for the leaf checks (default: one per CPU core)")


def _fail(msg: str):
    raise ModelError([Diagnostic("E402", msg)])


def run(args) -> int:
    from cvnl_lang.verify.arb import SerialisationError, deserialize_obligation
    from cvnl_lang.verify.arb.recheck import recheck_certificates
    from cvnl_lang.verify.arb.bundle import bundle_items
    import os
    if os.path.isdir(args.cert):
        args.cert = os.path.join(args.cert, "certificate.json")
    try:
        with open(args.cert, encoding="utf-8") as f:
            data = json.load(f)
        items = bundle_items(data, os.path.dirname(os.path.abspath(args.cert)))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, ValueError) as e:
        _fail(f"cannot read certificate file {args.cert}: {e}")
    # the leaves of all certificates are split over the cores: each leaf is checked on its own, and
    # the thousands of leaves of a neural query are most of a re-check's time
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    if isinstance(data, dict) and "cvnl_certificate" in data:
        return _check_claim(args, data, max(1, jobs))
    reports, all_ok = [], True
    checkable = []   # (item index, obligation, leaf certificate), re-checked together below
    for k, item in enumerate(items):
        if item.get("obligation") is None or item.get("certificate") is None:
            continue
        try:
            checkable.append((k, deserialize_obligation(item["obligation"]), item["certificate"]))
        except (SerialisationError, KeyError, TypeError) as e:
            _fail(f"item {k} of {args.cert}: {e}")
    # one pool over the leaves of every item (recheck_certificates), each item's verdict in order
    rechecked = recheck_certificates([(ob, cert) for _, ob, cert in checkable], jobs=max(1, jobs))
    obligations = {k: ob for k, ob, _ in checkable}
    for k, item in enumerate(items):
        if k not in obligations:
            all_ok = False
            reports.append({"id": item.get("id"), "ok": False, "leaves": 0,
                            "failures": ["no serialised obligation or leaf certificate to re-check"]})
            if not args.json:
                print(f"{item.get('id')}: REJECTED (nothing to re-check)")
            continue
        ok, details = next(rechecked)
        all_ok &= ok
        details["ok"] = ok
        reports.append(details)
        if not args.json:
            status = "ok" if ok else "REJECTED"
            print(f"{obligations[k].id}: {status} ({details['leaves']} leaves)", flush=True)
            for msg in details["failures"]:
                print(f"  - {msg}")
    if args.json:
        json.dump(reports, sys.stdout, indent=2)
        print()
    return 0 if all_ok else 1


def _check_claim(args, data: dict, jobs: int) -> int:
    import os
    from cvnl_lang.verify.check import check_certificate

    def progress(id_, problem):
        if not args.json:
            print(f"{id_}: {'ok' if problem is None else 'REJECTED: ' + problem}", flush=True)

    report = check_certificate(data, os.path.dirname(os.path.abspath(args.cert)), jobs=jobs, on_item=progress)
    if args.json:
        json.dump(report.to_json(), sys.stdout, indent=2)
        print()
    else:
        for line in report.conclusions:
            print(f"derived: {line}")
        if report.ok and data.get("result") == "refuted":
            print("recheck: the refutation is re-derived (the model's exact linearisation, its eigenvalue "
                  "proved with arb)")
        elif report.ok:
            print(f"recheck: the claim is re-derived ({report.answers_used} of {report.answers_listed} answers used, "
                  "each re-checked with arb)")
        else:
            print(f"recheck: REJECTED at {report.failure}")
    return 0 if report.ok else 1
