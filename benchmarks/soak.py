"""Soak run: a continuous simulated `maru session` with faults injected at random times.

    python3 benchmarks/soak.py --minutes 60 --seed 0

It starts `maru session --driver sim --instances alternating:K --speed 4 --results ... --record
... --on lost=reposition,tipped=reposition` as a process of its own, finds the supervised children's pids in the supervisor's log
(`started NAME (pid N)`, `NAME: restarted (..., pid N)`), and at random times SIGKILLs an agent,
the pose server or the simulated driver, or puts a burst of garbage on one fleet topic. Each
minute, and at the end, it prints episodes run, outcomes, faults, restarts and memory (RSS from
/proc/PID/status). It stops the session itself (SIGTERM: e-stop, then every process stops) and
exits 1 if an episode was lost (result indices not contiguous, or one twice), the session ended
early, a process grew by more than `--limit-mb` within one lifetime, or a process outlived it.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FAULTS = ("agent", "pose", "driver", "garbage")
SAMPLE_S = 5.0  # between memory samples
WARMUP_S = 20.0  # a process's memory baseline is taken once it has run this long (imports, first plans) and been primed
STOP_TIMEOUT_S = 60.0  # for the session to stop everything after SIGTERM
STARTED = re.compile(r"^\[supervisor\] started (\S+) \(pid (\d+)\)")
RESTARTED = re.compile(r"^\[supervisor\] (\S+): restarted \(restart \d+, pid (\d+)\)")


def rss_mb(pid: int) -> float | None:
    """Resident memory of a live process in MB, None once it is gone."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    if "\nState:\tZ" in text:
        return None
    match = re.search(r"^VmRSS:\s+(\d+) kB", text, re.M)
    return int(match.group(1)) / 1024 if match else None


def alive(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "\nState:\tZ" not in status


@dataclass
class Life:
    """One process lifetime (a restart is a new one): its memory samples after warm-up."""

    name: str
    pid: int
    seen_at: float
    primed_at: float | None = None
    warm_mb: float | None = None  # just before priming
    samples: list[tuple[float, float]] = field(default_factory=list)

    def growth(self) -> float:
        """Peak RSS over the baseline, not the last sample: a process shrinks while it stops."""
        return max(mb for _, mb in self.samples) - self.samples[0][1] if self.samples else 0.0


class SupervisorLog:
    """Follows RUN_DIR/logs/all.log: each child's current pid and the restarts it logged."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0
        self.pids: dict[str, int] = {}
        self.restarts: Counter[str] = Counter()

    def poll(self) -> list[tuple[str, int]]:
        """New (name, pid) pairs since the last poll."""
        if not self.path.exists():
            return []
        with self.path.open("rb") as f:
            f.seek(self._offset)
            data = f.read()
        cut = data.rfind(b"\n") + 1
        self._offset += cut
        new = []
        for line in data[:cut].decode(errors="replace").splitlines():
            for pattern, restart in ((STARTED, False), (RESTARTED, True)):
                match = pattern.match(line)
                if match:
                    name, pid = match.group(1), int(match.group(2))
                    self.pids[name] = pid
                    self.restarts[name] += restart
                    new.append((name, pid))
        return new


def read_indices(path: Path) -> tuple[list[int], Counter[str]]:
    """Episode indices in file order and outcomes by kind (a line cut short at the end is skipped)."""
    if not path.exists():
        return [], Counter()
    indices, outcomes = [], Counter()
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        indices.append(int(record["index"]))
        outcomes[str(record["outcome"])] += 1
    return indices, outcomes


def lost_episodes(indices: list[int]) -> str | None:
    """Why the results are not the episodes 0..n-1, each once, in order; None when they are."""
    duplicates = sorted(i for i, n in Counter(indices).items() if n > 1)
    if duplicates:
        return f"episodes recorded twice: {duplicates[:10]}"
    if indices != list(range(len(indices))):
        missing = sorted(set(range(max(indices) + 1)) - set(indices))
        return f"episode indices not contiguous (missing {missing[:10]})" if missing else "episodes out of order"
    return None


def garbage(key_model: str, rng: random.Random, kind: str | None = None) -> bytes:
    """One refused payload: broken JSON, the wrong shape, a future schema version or 1.2 MB."""
    kind = kind or rng.choice(("malformed", "invalid", "version", "oversized"))
    if kind == "malformed":
        return b'\xff\xfd{"v": 1, "robot_id": '
    if kind == "invalid":
        return b'{"v": 1, "unexpected": [1, 2, 3]}'
    if kind == "version":
        return json.dumps({"v": 99, "robot_id": 1, "t": 1.0, "model": key_model}).encode()
    return b"[" + b"0," * 600_000 + b"0]"


class Garbage:
    """A stranger's Zenoh session on the fleet's router, putting bursts of refused payloads."""

    def __init__(self, router: str, prefix: str, robots: list[int]) -> None:
        import zenoh

        from maru_fleet.bus import BusConfig
        from maru_fleet.keys import Keys

        self.session = zenoh.open(BusConfig(prefix=prefix, connect=(router,)).to_zenoh())
        keys = Keys(prefix)
        self.topics = [keys.fleet_states, keys.estop, keys.estop_release, keys.clock, keys.sim_teleport]
        for rid in robots:
            self.topics += [keys.status(rid), keys.wheels(rid), keys.goal(rid), keys.plan(rid)]

    def burst(self, rng: random.Random, count: int = 200) -> str:
        key = rng.choice(self.topics)
        for _ in range(count):
            self.session.put(key, garbage(key, rng))
            time.sleep(0.005)
        return key

    def prime(self, rng: random.Random) -> None:
        """Five payloads of each refused kind on every topic, so that every process has seen each kind
        before its baseline. That step was about 20 MB per process while Zenoh's shared memory was on
        (the sender's pool mapped by every receiver); it is now about 1 MB."""
        for _ in range(5):
            for key in self.topics:
                for kind in ("malformed", "invalid", "version", "oversized"):
                    self.session.put(key, garbage(key, rng, kind))
                time.sleep(0.05)  # paced over ~8 s: a flood at once stalls a loaded 2-core machine

    def close(self) -> None:
        self.session.close()


class Soak:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.rng = random.Random(args.seed)
        self.run_dir: Path = args.run_dir
        self.results = self.run_dir / "results.jsonl"
        self.record = self.run_dir / "session.mcap"
        self.log = SupervisorLog(self.run_dir / "logs" / "all.log")
        self.lives: dict[int, Life] = {}
        self.faults: Counter[str] = Counter()
        self.skipped = 0
        self.primings = 0
        self.garbage: Garbage | None = None
        self.proc: subprocess.Popen | None = None
        self.t0 = time.monotonic()
        self.memory_csv = None

    def start(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.memory_csv = (self.run_dir / "memory.csv").open("w", buffering=1)
        self.memory_csv.write("minute,name,pid,rss_mb\n")
        argv = [
            sys.executable, "-c", "from deploy.cli import main; main()", "session", "--driver", "sim",
            "--robots", str(self.args.robots), "--instances", f"alternating:{self.args.episodes}",
            "--seed", str(self.args.seed), "--speed", str(self.args.speed), "--results", str(self.results),
            "--record", str(self.record), "--run-dir", str(self.run_dir),
            "--on", "lost=reposition,tipped=reposition",  # unattended: the default for these is to pause
        ]
        self.session_log = (self.run_dir / "session.log").open("w")
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(argv, cwd=REPO, stdin=subprocess.DEVNULL, stdout=self.session_log,
                                     stderr=subprocess.STDOUT, env=env, start_new_session=True)
        self.lives[self.proc.pid] = Life("session", self.proc.pid, time.monotonic())

    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def sample(self) -> None:
        for name, pid in self.log.poll():
            self.lives.setdefault(pid, Life(name, pid, time.monotonic()))
        indices, _ = read_indices(self.results)
        now = time.monotonic()
        due = [life for life in self.lives.values()
               if life.primed_at is None and indices and now - life.seen_at >= WARMUP_S and alive(life.pid)]
        for life in due:
            life.warm_mb = rss_mb(life.pid)
        if due:
            self.bus_garbage().prime(self.rng)
            self.primings += 1
            for life in due:
                life.primed_at = time.monotonic()
        for life in self.lives.values():
            mb = rss_mb(life.pid)
            if mb is not None and life.primed_at is not None and now - life.primed_at >= SAMPLE_S / 2:
                life.samples.append((now, mb))
            if mb is not None:
                self.memory_csv.write(f"{self.elapsed() / 60:.2f},{life.name},{life.pid},{mb:.1f}\n")

    def bus_garbage(self) -> Garbage:
        if self.garbage is None:
            import yaml

            data = yaml.safe_load((self.run_dir / "lab.yaml").read_text())
            self.garbage = Garbage(data["router"], data["prefix"], [r["id"] for r in data["robots"]])
        return self.garbage

    def inject(self) -> None:
        kind = self.rng.choice(self.args.faults)
        if kind == "garbage":
            key = self.bus_garbage().burst(self.rng)
            self.faults[kind] += 1
            print(f"[{self.elapsed() / 60:5.1f} min] fault: 200 garbage payloads on {key}", flush=True)
            return
        names = sorted(n for n in self.log.pids if n.startswith("agent-")) if kind == "agent" else [kind]
        name = self.rng.choice(names) if names else kind
        pid = self.log.pids.get(name)
        if pid is None or not alive(pid):  # not started yet, or between a crash and its restart
            self.skipped += 1
            return
        os.kill(pid, signal.SIGKILL)
        self.faults[kind] += 1
        print(f"[{self.elapsed() / 60:5.1f} min] fault: SIGKILL {name} (pid {pid})", flush=True)

    def report(self) -> str:
        indices, outcomes = read_indices(self.results)
        current = {life.name: life for life in self.lives.values() if life.samples and alive(life.pid)}
        mem = " ".join(f"{n}={current[n].samples[-1][1]:.0f}" for n in sorted(current))
        return (f"[{self.elapsed() / 60:5.1f} min] episodes {len(indices)} ({_counts(outcomes)}); "
                f"faults {sum(self.faults.values())} ({_counts(self.faults)}); "
                f"restarts {sum(self.log.restarts.values())}; RSS MB {mem or '-'}")

    def run(self) -> int:
        deadline = self.t0 + self.args.minutes * 60
        next_sample = next_minute = 0.0
        next_fault = None
        early = None
        self.start()
        try:
            while time.monotonic() < deadline:
                time.sleep(0.2)
                now = time.monotonic()
                if self.proc.poll() is not None:
                    early = self.proc.returncode
                    break
                if now >= next_sample:
                    self.sample()
                    next_sample = now + SAMPLE_S
                if next_fault is None and read_indices(self.results)[0]:
                    next_fault = now + self.rng.expovariate(1 / self.args.fault_every)  # faults once the fleet runs
                if next_fault is not None and now >= next_fault:
                    self.inject()
                    next_fault = now + max(5.0, self.rng.expovariate(1 / self.args.fault_every))
                if now >= next_minute:
                    if next_minute:
                        print(self.report(), flush=True)
                    next_minute = (next_minute or now) + 60
            self.sample()
        finally:
            stragglers = self.stop()
        return self.verdict(early, stragglers)

    def stop(self) -> list[str]:
        """SIGTERM the session (it e-stops and stops its children), SIGKILL if it hangs; then sweep."""
        if self.garbage is not None:
            self.garbage.close()
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
        self.session_log.close()
        self.memory_csv.close()
        self.log.poll()
        time.sleep(1.0)
        stragglers = []
        for life in self.lives.values():
            if alive(life.pid):
                stragglers.append(f"{life.name} (pid {life.pid})")
                os.kill(life.pid, signal.SIGKILL)
        return stragglers

    def verdict(self, early: int | None, stragglers: list[str]) -> int:
        indices, _ = read_indices(self.results)
        print(self.report())
        print(f"faults skipped (target not running at that moment): {self.skipped}; "
              f"priming bursts (before baselines, not counted as faults): {self.primings}")
        print(f"restarts by child: {_counts(self.log.restarts) or 'none'}")
        by_name: dict[str, list[Life]] = {}
        for life in self.lives.values():
            by_name.setdefault(life.name, []).append(life)
        print(f"{'process':<10} {'lives':>5} {'warm MB':>8} {'primed step':>11} {'start MB':>9} {'end MB':>8} "
              f"{'max growth MB':>14} {'longest life min':>17}")
        worst = []
        for name in sorted(by_name, key=lambda n: (n != "session", n)):
            lives = [life for life in by_name[name] if life.samples]
            if not lives:
                continue
            start, end = lives[0].samples[0][1], lives[-1].samples[-1][1]
            growth = max(life.growth() for life in lives)
            longest = max(life.samples[-1][0] - life.samples[0][0] for life in lives) / 60
            warm = lives[0].warm_mb or start
            print(f"{name:<10} {len(by_name[name]):>5} {warm:>8.1f} {start - warm:>11.1f} {start:>9.1f} {end:>8.1f} {growth:>14.1f} {longest:>17.1f}")
            if growth > self.args.limit_mb:
                worst.append(f"{name} grew {growth:.1f} MB")
        problems = []
        if early is not None:
            problems.append(f"the session ended by itself with code {early} (see {self.run_dir}/session.log)")
        if (why := lost_episodes(indices)) is not None:
            problems.append(why)
        problems += [f"{w} (limit {self.args.limit_mb:.0f} MB)" for w in worst]
        problems += [f"{s} outlived the session" for s in stragglers]
        if self.record.exists():
            print(f"recording {self.record}: {self.record.stat().st_size / 1e6:.0f} MB")
        for problem in problems:
            print(f"FAIL: {problem}")
        if not problems:
            print(f"OK: {len(indices)} episodes, none lost; no process grew by more than {self.args.limit_mb:.0f} MB")
        return 1 if problems else 0


def _counts(counter: Counter[str]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(counter.items()))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="how long to run (default 60)")
    parser.add_argument("--seed", type=int, default=0, help="seeds the instances and the faults")
    parser.add_argument("--robots", type=int, default=7)
    parser.add_argument("--speed", type=float, default=4.0, help="simulation seconds per wall second")
    parser.add_argument("--episodes", type=int, default=100_000, help="K of alternating:K (more than can run)")
    parser.add_argument("--fault-every", type=float, default=30.0, help="mean seconds between faults")
    parser.add_argument("--faults", type=lambda s: s.split(","), default=list(FAULTS),
                        help=f"kinds to inject, comma-separated (default {','.join(FAULTS)})")
    parser.add_argument("--limit-mb", type=float, default=20.0, help="most RSS growth allowed within one process lifetime")
    parser.add_argument("--run-dir", type=Path, default=REPO / "runs" / f"soak-{datetime.now():%Y%m%d-%H%M%S}")
    return Soak(parser.parse_args()).run()


if __name__ == "__main__":
    sys.exit(main())
