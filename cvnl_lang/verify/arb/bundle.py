"""The re-check bundle file read by ``cvnlc recheck`` (format ``cvnl.recheck/1``)::

    {"format": "cvnl.recheck/1",
     "items": [{"obligation": <cvnl.obligation/1 dict>, "certificate": <cvnl.bnb/1 dict>}, ...]}

A bare JSON list of such items is accepted too. Written atomically (temp file + os.replace).
"""
from __future__ import annotations

import json
import os

from cvnl_lang.fsutil import atomic_write_text

from .serialize import serialize_obligation

FORMAT = "cvnl.recheck/1"


def bundle(pairs) -> dict:
    """pairs: iterable of (Obligation, certificate dict)."""
    return {"format": FORMAT,
            "items": [{"obligation": serialize_obligation(ob), "certificate": cert} for ob, cert in pairs]}


def write_bundle(path: str, pairs) -> None:
    atomic_write_text(path, json.dumps(bundle(pairs)))


def _leaves(entry: dict, base_dir: str | None):
    """An obligation's leaf certificate: inline, or in the run's answer cache (large runs)."""
    if entry.get("certificate") is not None or not entry.get("certificate_file"):
        return entry.get("certificate")
    try:
        with open(os.path.join(base_dir or ".", entry["certificate_file"]), encoding="utf-8") as f:
            return json.load(f).get("certificate")
    except (OSError, ValueError):
        return None


def bundle_items(data, base_dir: str | None = None) -> list:
    """Items of a bundle, a bare list, or a pipeline certificate.json (``cvnl_certificate``: every
    obligation it rests on; one without a leaf certificate is kept, and then fails the re-check)."""
    if isinstance(data, list):
        return data
    if isinstance(data, dict) and "cvnl_certificate" in data:
        return [{"obligation": o.get("obligation"), "certificate": _leaves(o, base_dir), "id": o.get("id")}
                for o in data.get("obligations", [])]
    if isinstance(data, dict) and isinstance(data.get("items"), list):
        return data["items"]
    raise ValueError("expected a cvnl.recheck/1 object or a list of {obligation, certificate} items")
