"""A rehearsal's working folder: the pedal's link, the sims' sockets, certificates and
state, the server's state. Removed once the rehearsal ends; kept, and its path said,
where the rehearsal stopped on an error, for whoever looks into why (what a rehearsal
reports and records is in its own output folder either way)."""

from __future__ import annotations

import contextlib
import logging
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

log = logging.getLogger(__name__)


@contextlib.contextmanager
def work_folder(prefix: str, report: dict) -> Iterator[Path]:
    """A fresh folder for the rehearsal's run; `report`: its result, whose "error" (set by
    the end) keeps the folder, as an exception out of it does."""
    work = Path(tempfile.mkdtemp(prefix=prefix))
    try:
        yield work
    except BaseException:
        log.error("the rehearsal stopped: its working folder is kept: %s", work)
        raise
    if report.get("error"):
        log.error("the rehearsal ended on an error: its working folder is kept: %s", work)
    else:
        shutil.rmtree(work, ignore_errors=True)
