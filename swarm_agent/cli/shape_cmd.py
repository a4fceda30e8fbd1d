"""``swarm shape show|set``: read or change a running team's formation live."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from rich.console import Console

from swarm_agent.bus import keys, schema
from swarm_agent.bus.session import validate_endpoint

__all__ = ["register", "request_shape"]

_DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
_Connect = Annotated[str, typer.Option(help="Router endpoint.")]
_Team = Annotated[str, typer.Option(help="Team namespace.")]
_Timeout = Annotated[float, typer.Option(help="Reply timeout, s.")]


def request_shape(connect: str, team: str, req: schema.ShapeSetRequest | None, *,
                  timeout: float) -> schema.ShapeMsg:
    """Ask a team's shape server for its schedule, or to retarget it (see :func:`request_shape_full`)."""
    return request_shape_full(connect, team, req, timeout=timeout)[0]


def request_shape_full(connect: str, team: str, req: schema.ShapeSetRequest | None, *,
                       timeout: float) -> tuple[schema.ShapeMsg, str | None]:
    """Ask a team's shape server for its schedule, or to retarget it.

    Parameters
    ----------
    connect : str
        Router endpoint.
    team : str
        Team namespace.
    req : ShapeSetRequest or None
        Targets; None only reads the current schedule.
    timeout : float
        Bound on the wait for the reply, s.

    Returns
    -------
    ShapeMsg
        The (new) schedule.
    str or None
        The server's warning (an infeasible but accepted shape), if any.

    Raises
    ------
    RuntimeError
        If no shape server answered, or it refused the request (the reason is given).
    """
    from swarm_agent.bus.session import open_client

    key = keys.shape_key(team) if req is None else keys.shape_set_key(team)
    payload = None if req is None else schema.encode_shape_set(req)
    with open_client(connect) as session:
        for reply in session.get(key, payload=payload, timeout=timeout):
            if reply.ok is not None:
                att = reply.ok.attachment
                warning = None if att is None else att.to_bytes().decode(errors="replace")[:1000]
                return schema.decode_shape(reply.ok.payload.to_bytes()), warning
            if reply.err is not None:
                raise RuntimeError(f"shape server refused: {reply.err.payload.to_bytes().decode()}")
    raise RuntimeError(f"no shape server answered on {key} via {connect} within {timeout} s")


def register(app: typer.Typer) -> None:
    """Attach the ``shape`` command group to ``app``."""
    from .common import fail

    shape = typer.Typer(rich_markup_mode=None, help="Formation shape of a running team.", no_args_is_help=True)
    app.add_typer(shape, name="shape")

    def show_schedule(msg: schema.ShapeMsg) -> None:
        typer.echo(json.dumps({"seq": msg.seq, "schedule": msg.schedule.to_dict()}, indent=1))

    @shape.command("show")
    def show(connect: _Connect = _DEFAULT_CONNECT, team: _Team = "run",
             timeout: _Timeout = 5.0) -> None:
        """Print the team's current shape schedule."""
        try:
            show_schedule(request_shape(connect, keys.validate_team(team), None,
                                        timeout=timeout))
        except (RuntimeError, ValueError) as exc:
            fail("swarm shape show", str(exc), code=1)

    @shape.command("set")
    def set_(
        a: Annotated[float | None, typer.Option("--a", help="Target radius a, m.")] = None,
        b: Annotated[float | None, typer.Option("--b", help="Target radius b, m.")] = None,
        m: Annotated[float | None, typer.Option("--m", help="Target exponent m.")] = None,
        star_offset: Annotated[float | None, typer.Option(
            help="Target star offset d_o, m.")] = None,
        ramp_s: Annotated[float, typer.Option(help="Linear ramp length, s (0: at once).")] = 30.0,
        center_x: Annotated[float | None, typer.Option(help="New centre x, m (at once).")] = None,
        center_y: Annotated[float | None, typer.Option(help="New centre y, m (at once).")] = None,
        rotation: Annotated[float | None, typer.Option(help="New rotation, rad (at once).")] = None,
        lobes: Annotated[int | None, typer.Option(
            help="Number of star lobes, 0-64 (at once; with --star-offset it shows).")] = None,
        connect: _Connect = _DEFAULT_CONNECT, team: _Team = "run", timeout: _Timeout = 5.0,
    ) -> None:
        """Ramp the running formation from its current values to new ones."""
        if all(v is None for v in (a, b, m, star_offset, center_x, center_y, rotation, lobes)):
            fail("swarm shape set", "give at least one of --a, --b, --m, --star-offset, "
                 "--center-x, --center-y, --rotation, --lobes")
        try:  # check the request as the server will, before connecting: bad input exits 2
            validate_endpoint(connect)
            keys.validate_team(team)
            req = schema.decode_shape_set(schema.encode_shape_set(
                schema.ShapeSetRequest(a, b, m, star_offset, ramp_s, center_x, center_y,
                                       rotation, lobes)))
        except ValueError as exc:
            fail("swarm shape set", f"{exc} (allowed: --a and --b in [1e-6, 1e4] m, --m in "
                 "[0.05, 20], --star-offset in [-1e4, 1e4] m, --ramp-s in [0, 1e6] s, "
                 "--center-x and --center-y in [-1e4, 1e4] m, --rotation in [-100, 100] rad, "
                 "--lobes in [0, 64])")
        try:
            msg, warning = request_shape_full(connect, team, req, timeout=timeout)
            if warning is not None:
                Console(stderr=True, highlight=False, soft_wrap=True).print(
                    f"swarm shape set: warning: {warning}", markup=False)
            show_schedule(msg)
        except (RuntimeError, ValueError) as exc:
            fail("swarm shape set", str(exc), code=1)
