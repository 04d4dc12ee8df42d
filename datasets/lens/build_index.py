"""Refresh hmbench's copy of Gyroflow's lens-profile database from a checkout of it.

    git clone https://github.com/gyroflow/lens_profiles
    python -m hmbench_datasets.lens.build_index lens_profiles            # writes datasets/lens/profiles.json.gz

Every ``*.json`` profile is read with ``profile.profile_from_json``; the ones it refuses
(post-processed or stretched pictures, other distortion models, incomplete calibrations) are
counted by reason and left out. A row keeps what ``database.find`` and undistortion need (see
``database.COLUMNS``), the camera matrix as hmbench reads it (centred principal point unless
asymmetrical, crop applied), floats to 7 significant digits. The header records the source,
the commit (``git rev-parse HEAD`` in the checkout), its date and the CC0 notice.
"""

from __future__ import annotations

import argparse
import gzip
import json
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any

from hmbench.errors import HmbenchError
from hmbench_datasets.lens.database import COLUMNS, INDEX, profile_mode, stabilisation
from hmbench_datasets.lens.profile import profile_from_json

LICENSE = ("CC0 1.0 Universal (public domain dedication), as github:gyroflow/lens_profiles states in its LICENSE; "
           "the profiles were calibrated by Gyroflow's users (each profile's calibrated_by)")


def _round(value: float) -> float:
    return float(f"{value:.7g}")


def build(checkout: Path) -> dict[str, Any]:
    """The index of every usable profile below ``checkout`` (see the module docstring)."""
    rows: list[list[Any]] = []
    skipped: Counter[str] = Counter()
    files = sorted(p for p in checkout.rglob("*.json") if ".git" not in p.parts)
    for path in files:
        rel = path.relative_to(checkout).as_posix()
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            profile = profile_from_json(data, rel, path.stem)
        except (HmbenchError, ValueError, UnicodeDecodeError) as exc:
            skipped[str(exc).split(": ", 1)[-1].split(" (")[0][:60]] += 1
            continue
        texts = (data.get("lens_model"), data.get("camera_setting"), path.stem)
        params = data.get("fisheye_params") or {}
        K = profile.K
        rows.append([rel, data.get("camera_brand") or "", data.get("camera_model") or "", data.get("lens_model") or "",
                     data.get("camera_setting") or "", profile.width, profile.height,
                     _round(float(data.get("fps") or 0.0)), bool(data.get("official")),
                     _round(float(params.get("RMS_error") or 0.0)),
                     profile_mode(*texts, data.get("camera_brand") or "", data.get("camera_model") or ""),
                     stabilisation(*texts),
                     profile.model, _round(K[0, 0]), _round(K[1, 1]), _round(K[0, 2]), _round(K[1, 2]),
                     [_round(c) for c in profile.D], profile.readout_ms])
    commit = _git(checkout, "rev-parse", "HEAD")
    return {"source": "github:gyroflow/lens_profiles", "commit": commit,
            "date": _git(checkout, "show", "-s", "--format=%cI", "HEAD"), "license": LICENSE,
            "files": len(files), "kept": len(rows), "skipped": dict(skipped.most_common()),
            "columns": list(COLUMNS), "rows": rows}


def _git(checkout: Path, *args: str) -> str | None:
    try:
        return subprocess.run(["git", "-C", str(checkout), *args], check=True, capture_output=True,
                              text=True).stdout.strip() or None
    except (OSError, subprocess.CalledProcessError):
        return None


def write(index: dict[str, Any], target: Path = INDEX) -> None:
    """Write ``index`` gzipped (no name, mtime 0: the same database gives the same bytes)."""
    data = json.dumps(index, ensure_ascii=False, separators=(",", ":")).encode("utf-8")
    tmp = target.with_suffix(".tmp")
    with open(tmp, "wb") as raw, gzip.GzipFile(filename="", fileobj=raw, mode="wb", compresslevel=9, mtime=0) as f:
        f.write(data)
    tmp.replace(target)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkout", type=Path, help="a checkout of github:gyroflow/lens_profiles")
    parser.add_argument("--out", type=Path, default=INDEX, help=f"where to write (default {INDEX})")
    args = parser.parse_args(argv)
    if not args.checkout.is_dir():
        print(f"{args.checkout}: not a folder; clone github:gyroflow/lens_profiles first", file=sys.stderr)
        return 2
    index = build(args.checkout)
    write(index, args.out)
    print(f"{args.out}: {index['kept']} of {index['files']} profiles (commit {index['commit']}); "
          f"left out: {index['skipped']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
