"""``swarm deploy``: certificates, docker-compose files and a stand-alone router."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from swarm_agent.entrypoint import check_cert_dir, fail

__all__ = ["register"]


def register(app: typer.Typer) -> None:
    """Attach the ``deploy`` command group to ``app``."""
    deploy = typer.Typer(rich_markup_mode=None, help="Deployment: certificates, docker-compose, routers.",
                         no_args_is_help=True)
    app.add_typer(deploy, name="deploy")

    @deploy.command("certs")
    def certs(
        robots: Annotated[int, typer.Option(help="Team size: one certificate per robot.")],
        out: Annotated[Path, typer.Option(help="Directory of the CA and certificates.")] = Path(
            "deploy/certs"),
        team: Annotated[str, typer.Option(help="Team namespace (part of every name).")] = "run",
        router_host: Annotated[list[str] | None, typer.Option(
            help="Name or address clients dial for the router (repeatable) "
                 "[default: localhost, 127.0.0.1, ::1, router].")] = None,
        days: Annotated[int, typer.Option(help="Validity of the leaf certificates, days.")] = 365,
        overwrite: Annotated[bool, typer.Option(
            "--overwrite", help="Replace existing leaf certificates (the CA is kept).")] = False,
        only: Annotated[str | None, typer.Option(
            help="Issue (or re-issue, with --overwrite) this one common name only, "
                 "e.g. robot-3.run (certificate rotation).")] = None,
        mix_teams: Annotated[bool, typer.Option(
            "--mix-teams", help="Allow certificates of several teams in one folder "
            "(refused by default).")] = False,
    ) -> None:
        """Create a CA and one certificate per process: robots, world-sim, shape server, operator.

        Private keys are written with mode 600. Keep ca.key off the robots.
        """
        from swarm_agent.deploy.certs import (
            DEFAULT_ROUTER_HOSTS,
            check_one_team,
            common_name,
            make_ca,
            make_leaf,
            make_team_certs,
            roles,
        )

        hosts = tuple(router_host) if router_host else DEFAULT_ROUTER_HOSTS
        try:
            if out.exists() and not out.is_dir():
                raise ValueError(f"--out {out} is a file, not a directory; give the folder "
                                 "of this team's certificates")
            if not 1 <= days <= 36500:
                raise ValueError(f"--days must be in [1, 36500], got {days}")
            if only is not None:
                router = common_name("router", team)
                allowed = {router, *roles(team, robots)}
                if only not in allowed:
                    raise ValueError(f"--only must be one of the team's names, e.g. "
                                     f"robot-0.{team} or {router}; got {only!r}")
                if not mix_teams:
                    check_one_team(out, team)
                if (out / f"{only}.pem").exists() and not overwrite:
                    raise FileExistsError(f"{out / only}.pem exists (add --overwrite to rotate)")
                if not (out / "ca.key").is_file():
                    make_ca(out)
                make_leaf(out, only, hosts=hosts if only == router else (), days=days)
                typer.echo(f"issued {only} in {out}")
                return
            made = make_team_certs(out, team=team, robots=robots, router_hosts=hosts, days=days,
                                   overwrite=overwrite, mix_teams=mix_teams)
        except (ValueError, FileExistsError, OSError) as exc:
            fail("swarm deploy certs", str(exc))
        typer.echo(f"{len(made)} certificates and the CA in {out}: " + ", ".join(list(made)[:4])
                   + (" ..." if len(made) > 4 else ""))

    @deploy.command("compose")
    def compose(
        robots: Annotated[int, typer.Option(help="Number of agent services.")],
        scenario: Annotated[str, typer.Option(help="Preset to run.")] = "S2",
        team: Annotated[str, typer.Option(help="Team namespace.")] = "run",
        secure: Annotated[bool, typer.Option(
            "--secure", help="Mutual TLS and access control (run `swarm deploy certs` into "
            "<out>/certs first).")] = False,
        router: Annotated[str, typer.Option(
            help="zenohd (official eclipse/zenoh image, REST on 127.0.0.1:8000 when open) "
                 "or python (this project's router).")] = "zenohd",
        mode: Annotated[str, typer.Option(help="lockstep or realtime.")] = "lockstep",
        out: Annotated[Path, typer.Option(
            help="Directory for docker-compose.yml and router.json5 (secure: "
                 "operator-router.json5 too).")] = Path("deploy/compose"),
        host_network: Annotated[bool, typer.Option(
            "--host-network", help="network_mode: host, every endpoint on 127.0.0.1 (engines "
            "without bridge networking).")] = False,
        duration: Annotated[float | None, typer.Option(
            help="World-sim run length, s [default: the preset's].")] = None,
        publish: Annotated[str | None, typer.Option(
            help="Host address the router's port is published on [default: 127.0.0.1 when "
                 "open, 0.0.0.0 when secure].")] = None,
        context: Annotated[str | None, typer.Option(
            help="Build context of the image, relative to --out [default: this checkout's "
                 "root].")] = None,
    ) -> None:
        """Write a docker-compose file: router, shape server, world-sim and N agents.

        Also writes .env (SWARM_UID/SWARM_GID: the containers run as you, so they can write
        ./runs and read ./certs) and makes ./runs.
        """
        from swarm_agent.deploy.compose import build_context, write_compose

        try:
            files = write_compose(
                out, robots=robots, scenario=scenario, team=team, secure=secure,
                router=router, mode=mode, host_network=host_network, duration=duration,
                publish=publish, context=context if context is not None else build_context(out))
        except (ValueError, OSError) as exc:
            fail("swarm deploy compose", str(exc))
        typer.echo("wrote " + " and ".join(str(out / name) for name in files))
        if secure and not (out / "certs" / "ca.pem").is_file():
            typer.echo(f"next: swarm deploy certs --robots {robots} --team {team} "
                       f"--out {out / 'certs'}")

    @deploy.command("sites")
    def sites_cmd(
        robots: Annotated[int, typer.Option(help="Team size.")],
        site: Annotated[list[str], typer.Option(
            help="NAME=HOST[:PORT]:IDS[+shape-server][+world-sim], repeatable, e.g. "
                 "a=10.0.0.1:0-2+world-sim (each site's router links to the earlier ones).")],
        out: Annotated[Path, typer.Option(help="One folder per site in here.")] = Path(
            "deploy/sites"),
        team: Annotated[str, typer.Option(help="Team namespace.")] = "run",
        scenario: Annotated[str, typer.Option(help="Preset to run.")] = "S2",
        mode: Annotated[str, typer.Option(help="lockstep or realtime.")] = "lockstep",
        secure: Annotated[bool, typer.Option(
            "--secure", help="Mutual TLS and access control (certificates in --cert-dir).")] = False,
        cert_dir: Annotated[str | None, typer.Option(
            help="Certificate folder as the sites see it [default: certs].")] = None,
    ) -> None:
        """Per-host configs of a team over several sites, one folder per host.

        Each holds the router config with its peers and the host's processes (team.json,
        site.json, start.sh).
        """
        from swarm_agent.deploy.sites import parse_site, write_sites

        try:
            made = write_sites(out, [parse_site(s) for s in site], robots=robots, team=team,
                               scenario=scenario, mode=mode, secure=secure, cert_dir=cert_dir)
        except (ValueError, OSError) as exc:
            fail("swarm deploy sites", str(exc))
        typer.echo(f"wrote {len(made)} site folders in {out}: {', '.join(made)}")
        if secure:
            # 127.0.0.1: each site's operator's router listens on its host's loopback
            hosts = " ".join(f"--router-host {h}" for h in dict.fromkeys(
                [*(parse_site(s).host for s in site), "127.0.0.1"]))
            typer.echo(f"next: swarm deploy certs --robots {robots} --team {team} {hosts} "
                       f"--out {out}/certs (copy it to each site)")

    @deploy.command("router")
    def router_cmd(
        config: Annotated[Path | None, typer.Option(help="Zenoh JSON5 config file.")] = None,
        listen: Annotated[list[str] | None, typer.Option(
            help="Endpoint to listen on (repeatable), e.g. tcp/0.0.0.0:7447.")] = None,
        connect: Annotated[list[str] | None, typer.Option(
            help="Another router to link to (repeatable), e.g. the other site's.")] = None,
        cert_dir: Annotated[Path | None, typer.Option(
            help="Secure profile: certificates from `swarm deploy certs` (router.TEAM.pem).")] = None,
        team: Annotated[str, typer.Option(help="Team of the access control.")] = "run",
        robots: Annotated[int | None, typer.Option(
            help="Team size (secure profile).")] = None,
    ) -> None:
        """Run a Zenoh router in Python until SIGTERM (no plugins: use zenohd for REST)."""
        from swarm_agent.deploy.certs import common_name
        from swarm_agent.deploy.router import build_config, run_router

        try:
            if cert_dir is not None:
                check_cert_dir(cert_dir, [common_name("router", team)])
            conf = build_config(config_file=config, listen=listen or [], connect=connect or [],
                                cert_dir=cert_dir, team=team, robots=robots)
        except (ValueError, OSError) as exc:
            fail("swarm deploy router", str(exc))
        try:
            code = run_router(conf)
        except Exception as exc:  # zenoh.ZError: the port is taken, a bad certificate...
            fail("swarm deploy router", str(exc).split(" at ")[0], code=1)
        raise typer.Exit(code)
