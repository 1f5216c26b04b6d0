"""`maru demo`: the full stack on simulated robots through a short continuous session."""

from __future__ import annotations

import time
from datetime import datetime
from pathlib import Path
from typing import Optional

import typer

from deploy.stack_options import DEFAULT_CONFIG, fail, free_loopback_endpoint, load_config_or_exit, stop_on_signals


def register(app: typer.Typer) -> None:
    @app.command("demo")
    def demo(
        robots: int = typer.Option(7, help="simulated robots (2-16)"),
        episodes: int = typer.Option(4, help="episodes of the continuous alternating session"),
        seed: int = typer.Option(0, help="seed of the generated session (maru recipe: circle radius 1.5)"),
        speed: float = typer.Option(1.0, help="simulation seconds per wall second"),
        method: Optional[str] = typer.Option(None, help="auto (default: wnum if trained weights exist, else vanilla), vanilla, tmpc, wnum, orca"),
        allow_untrained: bool = typer.Option(False, help="let wnum run an untrained planner (labelled UNTRAINED)"),
        config: Optional[Path] = typer.Option(None, "--config", help=f"simulated lab to start from (default {DEFAULT_CONFIG.name})"),
        run_dir: Optional[Path] = typer.Option(None, help="where logs go (default runs/demo-DATE-TIME)"),
    ) -> None:
        """Run the full stack (simulated driver, pose server, one agent per robot) through a session.

        Goals of one episode are the starts of the next; a live table shows progress and a
        summary closes the run. Exits 0 only when every episode ran to a verdict.
        """
        import numpy as np
        from rich.console import Console
        from rich.live import Live

        from deploy.fleet_stack import Fleet
        from deploy.session_view import MethodWatch, Throttle, progress, summary
        from maru_fleet.bus import BusError
        from maru_fleet.config import RobotConfig
        from maru_fleet.session.judge import JudgeRules
        from maru_fleet.session.runner import SessionError, SessionRunner
        from sim.instances import InstanceError, generate

        base = load_config_or_exit(config or DEFAULT_CONFIG)
        if base.driver != "sim":
            raise fail(f"{config}: maru demo runs simulated robots only (driver: sim); use `maru up` for hardware")
        if not 2 <= robots <= 16:
            raise fail(f"--robots {robots}: give 2 to 16")
        if episodes < 1:
            raise fail(f"--episodes {episodes}: give at least 1")
        try:
            inst = generate("alternating", episodes, robots, "diff-drive", seed)
        except InstanceError as error:
            raise fail(str(error)) from None
        chain = np.concatenate([inst.starts[:1], inst.goals])
        lab = base.model_copy(update={
            "robots": [RobotConfig(id=i) for i in range(1, robots + 1)],
            "router": free_loopback_endpoint(),
            "sim": base.sim.model_copy(update={"speed": speed}),
            "method": method or base.method,
            "allow_untrained": allow_untrained or base.allow_untrained,
        })
        if lab.method not in ("auto", "vanilla", "tmpc", "wnum", "orca"):
            raise fail(f"unknown method {lab.method!r}: use auto, vanilla, tmpc, wnum or orca")
        run_dir = run_dir or Path("runs") / f"demo-{datetime.now():%Y%m%d-%H%M%S}"
        console = Console()
        rules = JudgeRules(
            goal_threshold=lab.goal_tolerance, collision_distance=2 * lab.physical_radius, time_limit=30.0, v_max=0.6
        )
        stop = stop_on_signals()
        started = time.monotonic()
        results = []
        methods = None
        console.print(f"maru demo: {robots} simulated robots, {episodes} episodes, logs in {run_dir}/logs")
        try:
            with Fleet(lab, run_dir) as fleet:
                runner = SessionRunner(fleet.bus, lab.robot_ids, rules, stop=stop)
                methods = MethodWatch(fleet.bus)
                with console.status("starting driver, pose server and agents..."):
                    runner.wait_for_fleet(90.0)
                    fleet.place(chain[0], facing=chain[1])
                    fleet.clock.sleep(1.0)
                throttle = Throttle()
                with Live(console=console, refresh_per_second=4, transient=True) as live:

                    def show(judge, snapshot) -> None:
                        if throttle.ready():
                            live.update(progress(judge, snapshot, len(results), episodes, methods.label(), results))

                    runner.run_continuous(chain, on_progress=show, on_episode=lambda _k, judge: results.append(judge))
        except (SessionError, BusError) as error:
            label = methods.label() if methods is not None else lab.method
            if results:
                console.print(summary(results, label, time.monotonic() - started))
            raise fail(f"{error} (logs in {run_dir}/logs)", code=1) from None
        console.print(summary(results, methods.label(), time.monotonic() - started))
        if len(results) != episodes:
            raise fail(f"only {len(results)} of {episodes} episodes ran (logs in {run_dir}/logs)", code=1)

