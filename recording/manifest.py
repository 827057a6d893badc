"""The record's tamper evidence: every closed file's SHA-256, chained.

`manifest.json` beside the files says who operated, when, on which server and robot,
with which software, and lists the files in order; each entry's `chain` is the SHA-256
of the previous entry's chain and this file's hash, so a file altered, removed,
reordered or added after the fact shows, and `verify` names it. The manifest is
rewritten whole (to a temporary name, then renamed) after each file closes.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

MANIFEST = "manifest.json"
GENESIS = "0" * 64


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def link(previous_chain: str, sha256: str) -> str:
    return hashlib.sha256(f"{previous_chain}:{sha256}".encode()).hexdigest()


class Manifest:
    """The session's manifest, kept up to date as files close."""

    def __init__(self, folder: Path, session: dict):
        self.folder = Path(folder)
        self.data = {"version": 1, "session": dict(session), "files": []}
        self._write()

    def add(self, path: Path, first_time_ns: int | None, last_time_ns: int | None, messages: int) -> dict:
        previous = self.data["files"][-1]["chain"] if self.data["files"] else GENESIS
        sha = file_sha256(path)
        entry = {
            "name": path.name,
            "bytes": path.stat().st_size,
            "sha256": sha,
            "chain": link(previous, sha),
            "first_time_ns": first_time_ns,
            "last_time_ns": last_time_ns,
            "messages": messages,
        }
        self.data["files"].append(entry)
        self._write()
        return entry

    def update_session(self, **fields) -> None:
        self.data["session"].update(fields)
        self._write()

    def _write(self) -> None:
        tmp = self.folder / (MANIFEST + ".part")
        tmp.write_text(json.dumps(self.data, indent=1) + "\n")
        os.replace(tmp, self.folder / MANIFEST)


def verify(folder: Path) -> list[str]:
    """What is wrong with the record in `folder` (empty: every file is there, unaltered,
    in order, and no MCAP file is unlisted)."""
    folder = Path(folder)
    try:
        data = json.loads((folder / MANIFEST).read_text())
    except (OSError, ValueError) as e:
        return [f"{MANIFEST}: unreadable ({e})"]
    problems = []
    previous = GENESIS
    listed = set()
    for i, entry in enumerate(data.get("files", [])):
        name = entry.get("name", f"entry {i}")
        listed.add(name)
        path = folder / name
        if entry.get("chain") != link(previous, entry.get("sha256", "")):
            problems.append(f"{name}: the manifest's chain is broken here (an entry edited, removed or reordered)")
        previous = entry.get("chain", "")
        if not path.exists():
            problems.append(f"{name}: missing")
            continue
        if path.stat().st_size != entry.get("bytes"):
            problems.append(f"{name}: altered ({path.stat().st_size} bytes, {entry.get('bytes')} recorded)")
        elif file_sha256(path) != entry.get("sha256"):
            problems.append(f"{name}: altered (its SHA-256 differs from the manifest's)")
    for path in sorted(folder.glob("*.mcap")):
        if path.name not in listed and not path.name.endswith(".open.mcap"):
            problems.append(f"{path.name}: not in the manifest (added afterwards)")
    return problems
