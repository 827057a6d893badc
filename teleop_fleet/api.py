"""The station's HTTP side for the fleet console: the fleet's document, a job given to a
robot by hand (confirmed, never to a robot an operator holds), a request declined and a
level set (done by the robot, by its own console's rules)."""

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


class Answer(BaseModel):
    """A console's answer to a robot's request (declined from here)."""

    robot: str
    request: str
    answer: str = "decline"
    by: str = "console"


class Level(BaseModel):
    """A console's choice of a robot's level of autonomy, confirmed."""

    robot: str
    level: int
    confirm: bool = False
    by: str = "console"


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

    def ask(robot: str, message: dict) -> dict:
        try:
            answer = station.ask(robot, message)
        except ValueError as e:
            raise HTTPException(409, str(e)) from None
        if not answer.get("ok"):
            raise HTTPException(409, f"{robot}: {answer.get('reason')}")
        return {"robot": robot} | answer

    @app.post("/api/fleet/answer")
    def answer(body: Answer, authorization: str | None = Header(default=None)) -> dict:
        check(authorization)
        return ask(body.robot, {"type": "answer", "request": body.request, "answer": body.answer, "by": body.by})

    @app.post("/api/fleet/level")
    def level(body: Level, authorization: str | None = Header(default=None)) -> dict:
        check(authorization)
        if not body.confirm:
            raise HTTPException(409, f"{body.robot} to level {body.level} needs confirm=true")
        return ask(body.robot, {"type": "level", "level": body.level, "by": body.by})

    app.mount("/", StaticFiles(directory=PUBLIC), name="public")
    return app
