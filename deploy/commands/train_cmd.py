"""`maru train`: train the winding-number Planner with PPO on the batch simulator."""

from __future__ import annotations

import json
from pathlib import Path

import typer


def train(
    kinematics: str = typer.Option("diff-drive", help="holonomic or diff-drive"),
    robots: int = typer.Option(7, "--robots", "-n", help="agents per episode (one Planner per N)"),
    iterations: int = typer.Option(
        None, help="PPO iterations: one batch rollout and one update each [default 40; with --resume, as saved]"
    ),
    episodes: int = typer.Option(48, "--episodes-per-rollout", help="Random episodes simulated together per rollout"),
    arch: str = typer.Option(
        "mlp", help="actor: mlp (the published network) or pairwise (one shared network per neighbour, any fleet size)"
    ),
    seed: int = typer.Option(0, help="same seed and settings give the same curve"),
    out: Path = typer.Option(None, help="run directory (default runs/train-KIN-nN-sSEED)"),
    resume: bool = typer.Option(
        False, "--resume", help="continue the run in --out with its saved settings (only --iterations may change)"
    ),
    domain_randomisation: bool = typer.Option(
        False, "--domain-randomisation", help="randomise noise, quantisation, latency, wheels, dropouts"
    ),
    convention_prior: bool = typer.Option(
        False, "--convention-prior",
        help="first fit the actor to the passing convention (close neighbours ahead passed counter-clockwise), then PPO",
    ),
    convention_target: float = typer.Option(
        0.3, help="convention: target winding number (turns) of every engaged neighbour; larger passes more decisively"
    ),
    convention_near: float = typer.Option(
        0.8, help="convention: engage neighbours ahead closer than this surface gap"
    ),
    convention_course: float = typer.Option(
        0.0, help="convention: also engage neighbours on a collision course within this many seconds (0: off)"
    ),
    convention_clearance: float = typer.Option(
        0.5, help="convention: a course passing closer than this surface gap is a collision course"
    ),
    convention_side_band: float = typer.Option(
        0.0, help="convention: courses missing the ego by more than this keep their side; nearer ones go counter-clockwise "
        "(0: all counter-clockwise)",
    ),
    convention_side_own_speed: float = typer.Option(
        0.0, help="convention: the passing side follows the ego's own velocity, fully from this speed on, instead of "
        "its intended one (0: always the intended one)",
    ),
    convention_close_gap: float = typer.Option(
        0.0, help="convention: neighbours closer than this surface gap get a smaller target (0: never)"
    ),
    convention_close_floor: float = typer.Option(
        0.5, help="convention: the fraction of the target left at contact, with --convention-close-gap"
    ),
    convention_fit_steps: int = typer.Option(
        400, help="convention: Adam steps of the actor's fit (more follow the rule more closely on unseen geometry)"
    ),
    convention_anchor: float = typer.Option(
        0.0, help="convention: weight of its imitation loss kept in every PPO update, so PPO deviates only where it pays"
    ),
    log_std_init: float = typer.Option(-0.5, help="initial log standard deviation of the policy (before the tanh)"),
    eval_every: int = typer.Option(5, help="iterations between held-out evaluations"),
    eval_episodes: int = typer.Option(50, help="held-out Random episodes per evaluation"),
    lr: float = typer.Option(2e-4, help="Adam learning rate"),
    entropy: float = typer.Option(3e-3, help="entropy bonus coefficient"),
    minibatch: int = typer.Option(4096, help="PPO minibatch size (decisions)"),
    ship: bool = typer.Option(
        False, "--ship", help="copy the best evaluated planner (best.npz) into the package (loaded by default)"
    ),
) -> None:
    """Train a Planner (PPO, centralised critic, Random instances); writes log.csv, curve.png, checkpoints."""
    import torch
    from pydantic import ValidationError
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from sim.train.ppo import PPOConfig
    from sim.judge import JudgeSettings
    from sim.train.prior import ConventionPrior
    from sim.train.shipping import ship_planner
    from sim.train.trainer import Trainer, TrainError, TrainSettings

    torch.set_num_threads(1)
    suffix = ("-dr" if domain_randomisation else "") + ("-prior" if convention_prior else "")
    out = out or Path("runs") / f"train-{kinematics}-n{robots}-s{seed}{suffix}"
    try:
        if resume and (out / "settings.json").exists():
            saved = json.loads((out / "settings.json").read_text())
            settings = TrainSettings(**{**saved, "iterations": iterations or saved["iterations"]})
        else:
            settings = TrainSettings(
                kinematics=kinematics,
                robots=robots,
                arch=arch,
                seed=seed,
                iterations=iterations or 40,
                episodes_per_rollout=episodes,
                eval_every=eval_every,
                eval_episodes=eval_episodes,
                domain_randomisation=domain_randomisation,
                prior=ConventionPrior(
                    target=convention_target, engage_gap=convention_near, course_horizon=convention_course,
                    course_clearance=convention_clearance, side_band=convention_side_band,
                    side_own_speed=convention_side_own_speed, close_gap=convention_close_gap,
                    close_floor=convention_close_floor,
                    steps=convention_fit_steps, anchor=convention_anchor,
                    course_speed=JudgeSettings.for_kinematics(kinematics).v_max,
                ) if convention_prior else None,
                log_std_init=log_std_init,
                ppo=PPOConfig(lr=lr, entropy_coef=entropy, minibatch=minibatch),
            )
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(p) for p in first["loc"])
        typer.echo(f"error: --{field.replace('_', '-')}: {first['msg']}", err=True)
        raise typer.Exit(2) from None
    try:
        trainer = Trainer(settings, out, resume=resume)
    except TrainError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    with Progress(
        TextColumn("[bold]train"), BarColumn(), TextColumn("{task.completed}/{task.total} it"),
        TextColumn("{task.fields[status]}"), TimeElapsedColumn(), TimeRemainingColumn(),
    ) as bar:
        task = bar.add_task("train", total=settings.iterations, completed=trainer.iteration, status="")

        def on_iteration(row: dict[str, float]) -> None:
            status = f"train {100 * row['train_success']:.0f}%" if "train_success" in row else "fitted to the convention"
            if "eval_success" in row:
                status += f" | eval random {100 * row['eval_success']:.0f}% {row['eval_extra_time']:.2f}s"
                status += f", crossing {100 * row['eval_crossing_success']:.0f}% {row['eval_crossing_extra_time']:.2f}s"
            bar.update(task, completed=int(row["iteration"]), status=status)

        path = trainer.run(on_iteration)
    typer.echo(f"planner: {path}  (log {out / 'log.csv'}, curve {out / 'curve.png'}, {trainer.wall_s:.0f} s)")
    if ship:
        best = trainer.best_planner_path()
        if best is not None and trainer.best is not None:
            typer.echo(f"best: iteration {trainer.best['iteration']}, held-out score {trainer.best['score']:.3f}")
        shipped = ship_planner(best or path, out)
        typer.echo(f"shipped: {shipped}")


def register(app: typer.Typer) -> None:
    app.command("train")(train)
