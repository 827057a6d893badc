"""The robot's routes: health and status, the latency benchmark's timings, the stop any
credential may press and its reset, power, and the operator's confirmed take of a shared
robot's lease."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field

from teleop_server.access import SUPERVISOR, access_of, operator, reader
from teleop_server.estop import ResetRefused
from teleop_server.messages import dumps_in_pieces, json_safe
from teleop_server.runtime import TeleopRuntime

router = APIRouter()


class ResetRequest(BaseModel):
    """An e-stop reset through the API: deliberate, so it carries the confirmation."""

    confirm: str = Field(..., max_length=16, description='"reset"')


class PowerRequest(BaseModel):
    """Power on and stand (true), or sit and power off (false)."""

    on: bool


class LeaseRequest(BaseModel):
    """Take the lease from the client named (as shown), or acquire it when free (null)."""

    model_config = ConfigDict(populate_by_name=True)

    from_: str | None = Field(default=None, alias="from", max_length=128)
    confirm: str = Field(default="", max_length=32)


@router.get("/api/health")
async def health(request: Request):
    rt = access_of(request).runtime
    faults = rt.faults if rt is not None else {"server": "starting"}
    lease = rt.robot.lease() if rt is not None else None
    shared = {} if lease is None else {"lease": lease.snapshot()}  # who holds a shared robot
    if faults:
        return JSONResponse({"ok": False, "faults": faults} | shared, status_code=503)
    return {"ok": True} | shared


@router.get("/api/status")
async def status(rt: TeleopRuntime = Depends(reader)):
    return JSONResponse(json_safe(rt.status()))


@router.get("/api/latency")
async def latency(rt: TeleopRuntime = Depends(operator)):
    """Raw timings of frames, control and pedal, for the latency benchmark. Gathered and
    serialised off the event loop, in pieces: full buffers encoded at once held the
    interpreter long enough to hold the robot."""
    body = await asyncio.to_thread(lambda: dumps_in_pieces(rt.latency_records()))
    return Response(body, media_type="application/json")


@router.get("/api/frames/{number}/luma")
async def sent_luma(number: int, rt: TeleopRuntime = Depends(operator)):
    """Frame `number`'s luma as the server sent it (8-bit, width x height in the headers),
    where it was kept (`--keep-frames-every N`): what the latency bench compares the
    decoded picture with."""
    luma = rt.frames.kept_luma(number)
    if luma is None:
        raise HTTPException(404, f"frame {number} was not kept (teleop serve --keep-frames-every N keeps every Nth)")
    size = {"X-Width": str(luma.shape[1]), "X-Height": str(luma.shape[0])}
    return Response(luma.tobytes(), media_type="application/octet-stream", headers=size)


@router.post("/api/stop", status_code=204)
async def stop_robot(request: Request, rt: TeleopRuntime = Depends(reader)):
    """E-STOP: the base stops and the arm holds now, whoever commands; latched until this
    credential (or the supervisor) resets it. Any credential may stop."""
    rt.stop_robot(request.state.credential)


@router.post("/api/reset", status_code=204)
async def reset_stop(req: ResetRequest, request: Request, rt: TeleopRuntime = Depends(reader)):
    """Reset this credential's e-stop (the supervisor's resets every stop). Motion does
    not resume by itself."""
    who = request.state.credential
    try:
        rt.reset_estop(f"api:{who}", f"API ({who})", req.confirm, supervisor=who == SUPERVISOR)
    except ResetRefused as e:
        raise HTTPException(403, str(e)) from None


@router.post("/api/robot/power", status_code=204)
async def power(req: PowerRequest, request: Request, rt: TeleopRuntime = Depends(operator)):
    """Power on and stand, or sit and power off: never implicit at start (a real Spot)."""
    try:
        await rt.set_power(req.on, f"API ({request.state.credential})")
    except PermissionError as e:
        raise HTTPException(409, str(e)) from None
    except Exception as e:  # the robot refused: say why
        raise HTTPException(502, f"the robot refused: {type(e).__name__}: {e}") from None


@router.post("/api/robot/lease", status_code=204)
async def take_lease(req: LeaseRequest, request: Request, rt: TeleopRuntime = Depends(operator)):
    """Take a shared robot's lease from the client the operator was shown (`from`), or
    acquire it when free (`from` null): a person's confirmed action, never the server's."""
    if req.confirm != "take the lease":
        raise HTTPException(422, 'taking the lease is confirmed: "confirm": "take the lease"')
    try:
        await rt.take_lease(req.from_, f"API ({request.state.credential})")
    except ValueError as e:  # changed hands meanwhile, or no lease on this robot
        raise HTTPException(409, str(e)) from None
    except Exception as e:
        raise HTTPException(502, f"the robot refused: {type(e).__name__}: {e}") from None
