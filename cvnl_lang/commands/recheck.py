"""`cvnlc recheck CERT`: re-check certificates independently with arb ball arithmetic.

CERT is a ``cvnl.recheck/1`` bundle (see ``cvnl_lang.verify.arb.bundle``). Exit 0 when every
certificate passes, 2 when any is rejected, 3 when the file is unreadable or malformed.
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
    from cvnl_lang.verify.arb import SerialisationError, deserialize_obligation, recheck_certificate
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
    # the leaves of one certificate are split over the cores (5201 leaves of a neural inclusion
    # query: 34.2 s on one core, 19.4 s on two)
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    reports, all_ok = [], True
    for k, item in enumerate(items):
        if item.get("obligation") is None or item.get("certificate") is None:
            all_ok = False
            reports.append({"id": item.get("id"), "ok": False, "leaves": 0,
                            "failures": ["no serialised obligation or leaf certificate to re-check"]})
            if not args.json:
                print(f"{item.get('id')}: REJECTED (nothing to re-check)")
            continue
        try:
            ob = deserialize_obligation(item["obligation"])
            cert = item["certificate"]
        except (SerialisationError, KeyError, TypeError) as e:
            _fail(f"item {k} of {args.cert}: {e}")
        ok, details = recheck_certificate(ob, cert, jobs=max(1, jobs))
        all_ok &= ok
        details["ok"] = ok
        reports.append(details)
        if not args.json:
            status = "ok" if ok else "REJECTED"
            print(f"{ob.id}: {status} ({details['leaves']} leaves)")
            for msg in details["failures"]:
                print(f"  - {msg}")
    if args.json:
        json.dump(reports, sys.stdout, indent=2)
        print()
    return 0 if all_ok else 2
