"""The station's HTTP side for the fleet console: the fleet's document, and a job given
to a robot by hand (confirmed, never to a robot an operator holds)."""

from __future__ import annotations

import hmac
from pathlib import Path

from fastapi import FastAPI, Header, HTTPException
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel

#: The pages' folder (the console's page and its script beside the headset's).
PUBLIC = Path(__file__).resolve().parent.parent / "webxr_client" / "public"


class Allocation(BaseModel):
    """A console's click: this job to this robot, confirmed."""

    robot: str
    job: str
    confirm: bool = False


def make_app(station, token: str) -> FastAPI:
    app = FastAPI(title="teleop station")

    def check(authorization: str | None) -> None:
        given = (authorization or "").removeprefix("Bearer ")
        if not hmac.compare_digest(given.encode(), token.encode()):
            raise HTTPException(401, "a station token is needed (Authorization: Bearer TOKEN)")

    @app.get("/")
    def page() -> FileResponse:
        return FileResponse(PUBLIC / "fleet.html")  # the page holds no data: the API asks for the token

    @app.get("/api/fleet")
    def fleet(authorization: str | None = Header(default=None)) -> dict:
        check(authorization)
        return station.document()

    @app.get("/api/fleet/stats")
    def stats(authorization: str | None = Header(default=None)) -> dict:
        check(authorization)
        return station.stats()

    @app.post("/api/fleet/allocate")
    def allocate(body: Allocation, authorization: str | None = Header(default=None)) -> dict:
        check(authorization)
        if not body.confirm:
            raise HTTPException(409, f"giving {body.job} to {body.robot} needs confirm=true")
        try:
            station.pin(body.robot, body.job)
        except ValueError as e:
            raise HTTPException(409, str(e)) from None
        return {"robot": body.robot, "job": body.job}

    app.mount("/", StaticFiles(directory=PUBLIC), name="public")
    return app
