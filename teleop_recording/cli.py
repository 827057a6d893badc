"""`teleop record verify DIR`: is every file of a record there, unaltered, in order?
`teleop record recover DIR`: the readable part of a file a power cut left unfinished."""

from __future__ import annotations

from pathlib import Path


def _cmd_verify(args) -> int:
    from teleop_recording.manifest import MANIFEST, unfinished, verify

    folders = (
        [args.folder]
        if (args.folder / MANIFEST).exists()
        else sorted(p.parent for p in args.folder.glob(f"*/{MANIFEST}"))
    )
    if not folders:
        print(f"no {MANIFEST} in {args.folder} or its folders")
        return 2
    key = args.key_file.read_bytes() if args.key_file else None
    head = None
    if args.head:
        files, _, chain = args.head.partition(":")
        head = {"files": int(files), "head": chain}
    bad = 0
    for folder in folders:
        problems = verify(folder, key=key, head=head)
        if problems:
            bad += 1
            print(f"{folder}: ALTERED OR INCOMPLETE")
            for p in problems:
                print(f"  {p}")
        else:
            print(f"{folder}: intact")
        for note in unfinished(folder) if (folder / MANIFEST).exists() else []:
            print(f"  an unfinished file, its readable part recovered: {note}")
    return 1 if bad else 0


def _cmd_recover(args) -> int:
    from teleop_recording.manifest import MANIFEST, recover_folder

    if not (args.folder / MANIFEST).exists():
        print(f"no {MANIFEST} in {args.folder}")
        return 2
    done = recover_folder(args.folder)
    for line in done:
        print(line)
    if not done:
        print(f"{args.folder}: no unfinished file to recover")
    return 0


def add_parser(sub) -> None:
    rec = sub.add_parser("record", help="the mission record: check its tamper evidence, recover after a power cut")
    rec_sub = rec.add_subparsers(dest="record_command", required=True, metavar="ACTION")
    v = rec_sub.add_parser(
        "verify",
        help="check a record's files against its manifest (hashes, chain, nothing missing or added)",
        description="Exit 0 when intact; 1 naming each file altered, missing or added; 2 when there is no record.",
    )
    v.add_argument("folder", type=Path, help="a record folder (with manifest.json) or a folder of them")
    v.add_argument("--key-file", type=Path, default=None, help="the record's key (--record-key): check the signature")
    v.add_argument(
        "--head",
        default=None,
        metavar="FILES:CHAIN",
        help="the head a console kept of this record (its file count and chain): the chain must still hold it",
    )
    v.set_defaults(func=_cmd_verify)
    r = rec_sub.add_parser(
        "recover",
        help="save the readable part of a file the recording left unfinished (a power cut, a kill)",
        description="Each unfinished MCAP file's messages, up to where the disk lost it, are written into "
        "NAME.recovered.mcap and listed in the manifest; the original stays as it was.",
    )
    r.add_argument("folder", type=Path, help="a record folder (with manifest.json)")
    r.set_defaults(func=_cmd_recover)
