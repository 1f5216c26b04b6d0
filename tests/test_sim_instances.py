"""Instance loaders, their errors, and the generators' recipes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim.instances import (
    InstanceError,
    published_table,
    from_chain,
    generate,
    load,
    parse_spec,
)

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
BENCH = SHARED / "benchmarks"


def _min_gap(pos: np.ndarray) -> float:
    d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
    n = pos.shape[1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    return float(d.min())


def test_pairs_file_loads_starts_and_goals(tmp_path: Path) -> None:
    arr = np.random.default_rng(1).normal(size=(4, 2, 3, 2))
    path = tmp_path / "x-crossing.npy"
    np.save(path, arr)
    inst = load(path)
    assert inst.episodes == 4 and inst.robots == 3 and inst.kind == "crossing"
    np.testing.assert_array_equal(inst.starts, arr[:, 0])
    np.testing.assert_array_equal(inst.goals, arr[:, 1])


def test_chain_file_links_rows() -> None:
    chain = np.arange(4 * 3 * 2, dtype=float).reshape(4, 3, 2)
    inst = from_chain(chain, "chain")
    assert inst.episodes == 3
    for k in range(3):
        np.testing.assert_array_equal(inst.starts[k], chain[k])
        np.testing.assert_array_equal(inst.goals[k], chain[k + 1])


@pytest.mark.parametrize("shape", [(5, 3, 3, 2), (5, 2, 3), (5, 2, 3, 3), (7,), (1, 3, 2), (0, 2, 3, 2)])
def test_wrong_shapes_are_refused(tmp_path: Path, shape: tuple[int, ...]) -> None:
    path = tmp_path / "bad.npy"
    np.save(path, np.zeros(shape))
    with pytest.raises(InstanceError, match="shape"):
        load(path)


def test_robot_count_must_agree(tmp_path: Path) -> None:
    path = tmp_path / "p.npy"
    np.save(path, np.zeros((2, 2, 5, 2)))
    with pytest.raises(InstanceError, match="N = 5"):
        load(path, robots=7)
    np.save(path, np.zeros((3, 4, 2)))
    with pytest.raises(InstanceError, match="N = 4"):
        load(path, robots=3)


def test_missing_file_and_bad_specs(tmp_path: Path) -> None:
    with pytest.raises(InstanceError, match="not found"):
        parse_spec(str(tmp_path / "nope.npy"), "holonomic")
    for spec in ("random:0", "crossing:-3", "alternating:x", "spiral:4", "file.txt"):
        with pytest.raises(InstanceError):
            parse_spec(spec, "holonomic", robots=3)
    with pytest.raises(InstanceError, match="positive"):
        parse_spec("random:5", "holonomic", episodes=0)


@pytest.mark.parametrize(
    ("kinematics", "radius", "noise"), [("holonomic", 2.0, 0.4), ("diff-drive", 1.5, 0.3)]
)
@pytest.mark.parametrize("kind", ["random", "crossing", "alternating"])
def test_generator_recipe(kinematics: str, radius: float, noise: float, kind: str) -> None:
    inst = generate(kind, 40, 7, kinematics, seed=3)
    assert inst.starts.shape == (40, 7, 2) and inst.goals.shape == (40, 7, 2)
    for pos in (inst.starts, inst.goals):
        assert _min_gap(pos) >= 0.9
        r = np.linalg.norm(pos, axis=-1)
        # circle point plus per-axis noise: |p| within radius +- noise * sqrt(2)
        assert r.min() >= radius - noise * np.sqrt(2) - 1e-12
        assert r.max() <= radius + noise * np.sqrt(2) + 1e-12
        assert np.abs(pos).max() <= radius + noise + 1e-12
    if kind == "crossing":
        np.testing.assert_array_equal(inst.goals, -inst.starts)
    if kind == "alternating":
        np.testing.assert_array_equal(inst.starts[1:], inst.goals[:-1])
        np.testing.assert_array_equal(inst.goals[0::2], -inst.starts[0::2])
    if kind == "random":
        assert not np.allclose(inst.goals, -inst.starts)


def test_generators_are_seeded() -> None:
    a = generate("random", 10, 5, "holonomic", seed=11)
    b = generate("random", 10, 5, "holonomic", seed=11)
    c = generate("random", 10, 5, "holonomic", seed=12)
    np.testing.assert_array_equal(a.starts, b.starts)
    np.testing.assert_array_equal(a.goals, b.goals)
    assert not np.allclose(a.starts, c.starts)


def test_spec_generation_and_head(tmp_path: Path) -> None:
    inst = parse_spec("crossing:8", "diff-drive", robots=4, episodes=3, seed=2)
    assert (inst.episodes, inst.robots, inst.kind) == (3, 4, "crossing")
    path = tmp_path / "pairs.npy"
    np.save(path, np.zeros((6, 2, 3, 2)))
    assert parse_spec(str(path), "holonomic", robots=3, episodes=2).episodes == 2


def test_published_files_load() -> None:
    if not BENCH.is_dir():
        pytest.skip(f"shared benchmark files not found at {BENCH}")
    for n in (3, 5, 7, 9):
        for kind in ("random", "crossing"):
            inst = load(BENCH / f"holonomic-n{n}-{kind}.npy", robots=n)
            assert (inst.episodes, inst.robots, inst.kind) == (100, n, kind)
    chain = load(BENCH / "maru-n7-continuous.npy", robots=7)
    assert (chain.episodes, chain.robots, chain.kind) == (101, 7, "alternating")
    np.testing.assert_allclose(chain.goals[0], -chain.starts[0])


def test_the_papers_table_is_read_by_its_header(tmp_path) -> None:
    """Columns are found by name, so a reordered or wider table still reads right."""
    readme = tmp_path / "README.md"
    readme.write_text(
        "Intro text | with a bar\n\n"
        "| N | instances | WNumMPC | T-MPC | Vanilla MPC |\n|---|---|---|---|---|\n"
        "| 3 | Random | 99 / 0.41 | 99 / 0.37 | 99 / 0.39 |\n"
        "| 9 | Crossing | 100 / 1.75 | 90 / 3.27 | 88 / 8.12 |\n"
    )
    table = published_table(readme)
    assert set(table) == {(3, "random"), (9, "crossing")}
    assert table[(9, "crossing")] == {"wnum": (100.0, 1.75), "tmpc": (90.0, 3.27), "vanilla": (88.0, 8.12)}
