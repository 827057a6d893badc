"""The record's tamper evidence: every closed file's SHA-256, chained.

`manifest.json` beside the files says who operated, when, on which server and robot,
with which software, and lists the files in order; each entry's `chain` is the SHA-256
of the previous entry's chain and this file's hash, so a file altered, removed,
reordered or added after the fact shows, and `verify` names it. The manifest's seal
covers its session block (who operated) and the file count with the chain's head, so an
edited name shows too. With a key the robot does not hold the next time (`--record-key`,
kept by whoever verifies), the seal is HMAC-signed; and the chain's head goes to the
consoles as the record grows, so a record whose newest files were deleted, entries and
all, is caught against the head a console kept (`verify(head=...)`). The manifest is
rewritten whole (to a temporary name, synced,
then renamed) after each file closes, and each file is synced before it is listed: a
power cut loses at most the file that was open, which `verify` calls unfinished (not
tampered) and `recover` saves the readable part of (`recording.recover`).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
from pathlib import Path

MANIFEST = "manifest.json"
GENESIS = "0" * 64
VERSION = 2  # 2: sealed (session block and file count)


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def link(previous_chain: str, sha256: str) -> str:
    return hashlib.sha256(f"{previous_chain}:{sha256}".encode()).hexdigest()


def seal(data: dict) -> str:
    """The session block, the file count and the chain's head, hashed together."""
    files = data.get("files", [])
    head = files[-1].get("chain", "") if files else GENESIS
    session = json.dumps(data.get("session", {}), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(f"{session}:{len(files)}:{head}".encode()).hexdigest()


def sign(key: bytes, sealed: str) -> str:
    return hmac.new(key, sealed.encode(), hashlib.sha256).hexdigest()


def _sync_folder(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class Manifest:
    """The session's manifest, kept up to date as files close."""

    def __init__(self, folder: Path, session: dict, data: dict | None = None, key: bytes | None = None):
        self.folder = Path(folder)
        self.key = key
        self.data = data or {"version": VERSION, "session": dict(session), "files": []}
        self._write()

    @property
    def head(self) -> dict:
        """What a console keeps of the record as it grows: the file count and the chain's head."""
        files = self.data["files"]
        return {"files": len(files), "head": files[-1]["chain"] if files else GENESIS, "folder": self.folder.name}

    @classmethod
    def load(cls, folder: Path, key: bytes | None = None) -> Manifest:
        """The manifest already in `folder`, to list more files (a recovered one)."""
        data = json.loads((Path(folder) / MANIFEST).read_text())
        return cls(folder, data["session"], data, key)

    def add(self, path: Path, first_time_ns: int | None, last_time_ns: int | None, messages: int, **extra) -> dict:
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
        } | extra
        self.data["files"].append(entry)
        self._write()
        return entry

    def update_session(self, **fields) -> None:
        self.data["session"].update(fields)
        self._write()

    def _write(self) -> None:
        self.data["version"] = VERSION
        self.data["seal"] = seal(self.data)
        if self.key is not None:
            self.data["signature"] = sign(self.key, self.data["seal"])
        tmp = self.folder / (MANIFEST + ".part")
        with open(tmp, "w") as f:
            f.write(json.dumps(self.data, indent=1) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.folder / MANIFEST)
        _sync_folder(self.folder)


def verify(folder: Path, key: bytes | None = None, head: dict | None = None) -> list[str]:
    """What is wrong with the record in `folder` (empty: every file is there, unaltered,
    in order, the session block and file count as sealed, and no MCAP file is unlisted
    but an unfinished one whose readable part was recovered). With the record's `key`, the
    seal's signature is checked; with a `head` a console kept, the chain must still hold
    it, at its place."""
    from teleop_recording.recover import PLAIN_NAME, finished

    folder = Path(folder)
    try:
        data = json.loads((folder / MANIFEST).read_text())
    except (OSError, ValueError) as e:
        return [f"{MANIFEST}: unreadable ({e})"]
    problems = []
    if data.get("version", 1) >= 2 and data.get("seal") != seal(data):
        problems.append(f"{MANIFEST}: its session block or file count was edited (the seal differs)")
    if key is not None and not hmac.compare_digest(str(data.get("signature", "")), sign(key, str(data.get("seal")))):
        problems.append(f"{MANIFEST}: not signed with the record's key (rewritten without it)")
    chains = [str(e.get("chain", "")) for e in data.get("files", [])]
    if head is not None and head.get("files", 0) > 0:
        n = int(head["files"])
        if len(chains) < n or chains[n - 1] != head.get("head"):
            problems.append(
                f"{MANIFEST}: the chain no longer holds the head a console kept ({n} files, "
                f"{str(head.get('head'))[:12]}): files and their entries were removed or replaced"
            )
    previous = GENESIS
    listed, recovered_from = set(), set()
    for i, entry in enumerate(data.get("files", [])):
        name = str(entry.get("name", f"entry {i}"))
        if not PLAIN_NAME.match(name):
            problems.append(f"{name!r}: not a plain file name in this folder (not read)")
            continue
        listed.add(name)
        if entry.get("recovered_from"):
            recovered_from.add(str(entry["recovered_from"]))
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
        if path.name in listed or path.name.endswith(".open.mcap"):
            continue
        if not finished(path):
            if path.name not in recovered_from:
                problems.append(
                    f"{path.name}: unfinished (the recording was cut off, a power cut or a kill; not an edit): "
                    "`teleop record recover` saves its readable part"
                )
        else:
            problems.append(f"{path.name}: not in the manifest (added afterwards)")
    return problems


def unfinished(folder: Path) -> list[str]:
    """The unfinished files of a record whose readable part was recovered (a note, not a problem)."""
    data = json.loads((Path(folder) / MANIFEST).read_text())
    return [f"{e['recovered_from']} -> {e['name']}" for e in data.get("files", []) if e.get("recovered_from")]


def recover_folder(folder: Path) -> list[str]:
    """Each unfinished, unlisted file's readable part written as a valid MCAP file and
    listed (chained, `recovered_from` the original, which stays as it was)."""
    from teleop_recording.recover import finished, recover

    folder = Path(folder)
    manifest = Manifest.load(folder)
    listed = {e["name"] for e in manifest.data["files"]}
    done = {e.get("recovered_from") for e in manifest.data["files"]}
    out = []
    for path in sorted(folder.glob("*.mcap")):
        if path.name in listed or path.name in done or path.name.endswith(".recovered.mcap") or finished(path):
            continue
        new, count, first, last = recover(path)
        manifest.add(new, first, last, count, recovered_from=path.name)
        out.append(f"{path.name}: {count} messages recovered into {new.name}")
    return out
