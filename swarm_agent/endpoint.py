"""Where a running team is: ``endpoint.json`` in its run directory.

``swarm run`` writes it as soon as its router is up (and prints the same facts), so that the
companion commands find the team from the run directory alone: ``swarm stop --run DIR``,
``swarm shape set --run DIR``, ``swarm console --run DIR``, ``swarm record --run DIR``. In the
secure profile it names the certificate folder, and the companion takes the operator's
certificate from there unless ``SWARM_TLS_*`` are set.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from .bus import keys
from .bus.security import ENV_CA, ENV_CERT, ENV_KEY
from .bus.session import validate_endpoint

__all__ = ["ENDPOINT_NAME", "Endpoint", "read_endpoint", "write_endpoint"]

#: File name in the run directory.
ENDPOINT_NAME = "endpoint.json"


@dataclass(frozen=True)
class Endpoint:
    """A running team's address.

    Attributes
    ----------
    connect : str
        Router endpoint a process on this host dials (e.g. ``tcp/127.0.0.1:40123``).
    router : str
        The endpoint the router listens on (``0.0.0.0`` when robots on the network connect).
    team : str
        Key namespace.
    run_dir : str
        The run directory.
    console : str or None
        URL of the operator console, if one is served.
    foxglove : str or None
        WebSocket URL of the live Foxglove server (``swarm run --foxglove``), if one is served.
    cert_dir : str or None
        Certificates of the secure profile (None: open profile).
    pid : int
        The launcher's process id.
    """

    connect: str
    router: str
    team: str
    run_dir: str
    console: str | None = None
    foxglove: str | None = None
    cert_dir: str | None = None
    pid: int = 0

    def __post_init__(self) -> None:
        validate_endpoint(self.connect)
        keys.validate_team(self.team)

    def lines(self) -> list[str]:
        """What ``swarm run`` prints at start, one fact a line."""
        out = [f"router: {self.router}" + (f" (dial {self.connect})" if self.router != self.connect
                                           else ""),
               f"team: {self.team}", f"run directory: {self.run_dir}"]
        if self.console is not None:
            out.append(f"console: {self.console}")
        if self.foxglove is not None:
            out.append(f"foxglove: {self.foxglove} (in Foxglove: Open connection; "
                       "layout docs/foxglove-layout.json)")
        if self.cert_dir is not None:
            out.append(f"certificates: {self.cert_dir}")
        out.append(f"companion commands: swarm stop --run {self.run_dir}  |  "
                   f"swarm shape set --run {self.run_dir} --a 8 --b 10")
        return out

    def tls_env(self) -> dict[str, str]:
        """``SWARM_TLS_*`` of the operator certificate (secure profile), else nothing."""
        if self.cert_dir is None:
            return {}
        cn = f"operator.{self.team}"
        d = Path(self.cert_dir)
        return {ENV_CA: str(d / "ca.pem"), ENV_CERT: str(d / f"{cn}.pem"),
                ENV_KEY: str(d / f"{cn}.key")}

    def alive(self) -> bool:
        """Whether the launcher process still runs (on this host)."""
        if self.pid <= 0:
            return False
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True


def write_endpoint(run_dir: Path, endpoint: Endpoint) -> Path:
    """Write ``endpoint.json`` to ``run_dir`` (created if needed) atomically; return its path."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / ENDPOINT_NAME
    tmp = path.with_name(f".{ENDPOINT_NAME}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(asdict(endpoint), indent=2) + "\n")
    os.replace(tmp, path)
    return path


def read_endpoint(run_dir: Path) -> Endpoint:
    """Read ``endpoint.json`` of a run directory.

    Raises
    ------
    ValueError
        If there is no such file, or it is not a valid endpoint record.
    """
    path = Path(run_dir) / ENDPOINT_NAME
    try:
        data: Any = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path} not found: is {run_dir} the run directory of a "
                         "`swarm run`?") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read it ({exc})") from None
    fields = {"connect", "router", "team", "run_dir", "console", "foxglove", "cert_dir", "pid"}
    if not isinstance(data, dict) or not {"connect", "team"} <= data.keys():
        raise ValueError(f"{path}: not an endpoint record (needs connect and team)")
    try:
        return Endpoint(**{k: v for k, v in data.items() if k in fields})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {exc}") from None
