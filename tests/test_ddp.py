"""Data-parallel training on the CPU (gloo, 2 ranks under torchrun): the same steps as one process.

Each rank reads its share of every global batch and draws its samples' t, noise and latent dropout from
(seed, step, position), so 2 ranks and 1 process take the same steps. What is left is the order of float
reductions, which Adam amplifies on weights whose gradients nearly cancel: in float32 it alone moves some
tiny-preset tensors by up to 7e-3 relative in 5 steps (the same 1-process run with 2 threads instead of 1),
so the exact comparison runs in float64 (``--precision fp64``), where 1e-5 is a real bound, and the float32
runs, one thread per rank as torchrun sets it and one for the process, are held to 1e-3.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from wavediff.models.data.prepare import prepare
from wavediff.models.training import trainer as trainer_module
from wavediff.models.training.distributed import World
from wavediff.models.training.trainer import TrainConfig, Trainer
from wavediff.server.embedded import free_port

WAVEDIFF = Path(sys.executable).with_name("wavediff")
STEPS = 5
EXACT_TOLERANCE = 1e-5  # relative, per tensor (‖a − b‖ / ‖a‖), in float64
FP32_TOLERANCE = 1e-3  # the same in float32 (measured up to 5e-5 with one thread per rank and per process)
# The generator's global batch of 3 gives shares of 2 and 1, so the uneven shares' loss weights are part of
# the check; the detail predictor (no noise, the same split) takes 2, float64 being ~7x float32's time here.
EXACT = dict(precision="fp64", batch_size=3)
EXACT_DETAIL = dict(precision="fp64", batch_size=2)
FP32 = dict(precision="fp32", batch_size=4)
DEADLINE_S = 300  # a stuck run fails the test instead of hanging it; every wait below is on a condition


def _flags(role: str, data: Path, out: Path, steps: int, precision: str, batch_size: int,
           ckpt_every: int = STEPS) -> list[str]:
    """``wavediff train`` flags of the run that :func:`_one_process` makes in-process."""
    flags = ["train", role, "--data", str(data), "--out", str(out), "--steps", str(steps), "--preset", "tiny",
             "--batch-size", str(batch_size), "--lr", "2e-3", "--ckpt-every", str(ckpt_every), "--seed", "0",
             "--precision", precision]
    return flags + (["--encoder"] if role == "generator" else [])


def _one_process(role: str, data: Path, out: Path, precision: str, batch_size: int, steps: int = STEPS,
                 stop_at: int | None = None, resume: bool = False) -> Trainer:
    """The 1-process run, in this process with one thread (restored after: the trainer sets it globally)."""
    cfg = TrainConfig(role=role, data=str(data), out=str(out), preset="tiny", encoder=role == "generator",
                      steps=steps, batch_size=batch_size, lr=2e-3, ckpt_every=STEPS, val_size=2, seed=0, threads=1,
                      precision=precision)
    threads = torch.get_num_threads()
    try:
        trainer = Trainer(cfg, resume=resume)
        trainer.train(stop_at)
    finally:
        torch.set_num_threads(threads)
    return trainer


def _torchrun(*flags: str) -> subprocess.CompletedProcess[str]:
    """2 gloo ranks on this machine, as a user starts them; fails the test with the ranks' output."""
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "--no-python",
           str(WAVEDIFF), *flags]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=DEADLINE_S)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    return run


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ddp") / "tiny"
    prepare("synth:chair:6:0", out, resolution=32, levels=2, chunk_size=4)
    return out


@pytest.fixture(scope="module")
def exact_generator(data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """5 uninterrupted float64 steps of the generator and its encoder in one process."""
    out = tmp_path_factory.mktemp("reference") / "generator"
    _one_process("generator", data, out, **EXACT)
    return out


def _checkpoint(run: Path) -> dict[str, torch.Tensor]:
    """Every tensor of the run's latest checkpoint (raw and EMA weights of each network), by file and key."""
    return {f"{f.name}:{k}": v for f in sorted((run / "latest").glob("*.safetensors")) for k, v in load_file(f).items()}


def _relative_differences(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> dict[str, float]:
    assert a.keys() == b.keys()
    return {k: float((a[k].double() - b[k].double()).norm() / a[k].double().norm().clamp_min(1e-30)) for k in a}


def _assert_same_parameters(a: Path, b: Path, tolerance: float) -> None:
    diffs = _relative_differences(_checkpoint(a), _checkpoint(b))
    worst = max(diffs, key=diffs.__getitem__)
    assert diffs[worst] <= tolerance, f"{worst}: {diffs[worst]:.2e}"


def test_each_rank_reads_a_disjoint_share_of_every_global_batch(data: Path, tmp_path: Path) -> None:
    trainer = Trainer(TrainConfig(role="detail", data=str(data), out=str(tmp_path / "run"), preset="tiny",
                                  batch_size=3, val_size=2, precision="fp32"))
    for step in range(3):
        whole, detail, positions, size = trainer.share_of_batch(step)
        assert positions.tolist() == [0, 1, 2] and size == 3 and detail is not None
        shares = []
        for rank in range(2):
            trainer.world = World(rank, 2)
            shares.append(trainer.share_of_batch(step))
        trainer.world = World()
        assert [s[2].tolist() for s in shares] == [[0, 1], [2]] and all(s[3] == 3 for s in shares)
        assert torch.equal(torch.cat([s[0] for s in shares]), whole)
        assert torch.equal(torch.cat([s[1] for s in shares]), detail)


@pytest.mark.slow  # torchrun and its ranks start torch again: tens of seconds
@pytest.mark.parametrize("role", ["generator", "detail"])
def test_two_ranks_take_the_steps_of_one_process(data: Path, tmp_path: Path, exact_generator: Path,
                                                 role: str) -> None:
    """The generator with its encoder, and the detail predictor: 5 float64 steps on 2 ranks give every
    checkpoint tensor of the 1-process run within 1e-5; only rank 0 writes and prints."""
    reference, settings = exact_generator, EXACT
    if role == "detail":
        reference, settings = tmp_path / "one", EXACT_DETAIL
        _one_process(role, data, reference, **settings)
    run = _torchrun(*_flags(role, data, tmp_path / "two", STEPS, **settings))
    _assert_same_parameters(reference, tmp_path / "two", EXACT_TOLERANCE)
    printed = [json.loads(line) for line in run.stdout.splitlines() if line.startswith("{")]
    assert len(printed) == 1 and printed[0]["world_size"] == 2 and printed[0]["step"] == STEPS  # rank 0 alone
    assert json.loads((tmp_path / "two" / "train.json").read_text())["world_size"] == 2
    assert len((tmp_path / "two" / "log.csv").read_text().splitlines()) == 2  # header + step 5, written once


@pytest.mark.slow  # torchrun and its ranks start torch again: tens of seconds
def test_in_float32_two_ranks_follow_one_process(data: Path, tmp_path: Path) -> None:
    """The default arithmetic (oneDNN kernels, channels-last, DDP's buckets): within float32's noise."""
    _one_process("generator", data, tmp_path / "one", **FP32)
    _torchrun(*_flags("generator", data, tmp_path / "two", STEPS, **FP32))
    _assert_same_parameters(tmp_path / "one", tmp_path / "two", FP32_TOLERANCE)


def test_noise_tied_to_the_rank_instead_of_the_sample_is_caught(data: Path, tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """The tolerances separate: noise drawn by each sample's place in its rank's share (positions 0, 1 on
    both of 2 ranks) instead of in the global batch moves the parameters far more in 5 steps."""
    _one_process("generator", data, tmp_path / "right", **FP32)
    drawn_by_sample = trainer_module.sample_generators
    monkeypatch.setattr(trainer_module, "sample_generators",
                        lambda seed, step, positions: drawn_by_sample(seed, step, [j % 2 for j in positions]))
    _one_process("generator", data, tmp_path / "wrong", **FP32)
    diffs = _relative_differences(_checkpoint(tmp_path / "right"), _checkpoint(tmp_path / "wrong"))
    assert max(diffs.values()) > 10 * FP32_TOLERANCE


@pytest.mark.slow  # torchrun and its ranks start torch again: tens of seconds
def test_resume_across_world_sizes_lands_on_the_uninterrupted_run(data: Path, tmp_path: Path,
                                                                   exact_generator: Path) -> None:
    """1 process to step 2, 2 ranks to step 4, 1 process to step 5: the parameters of 5 uninterrupted steps."""
    run = tmp_path / "resumed"
    _one_process("generator", data, run, stop_at=2, **EXACT)
    _torchrun(*_flags("generator", data, run, 4, **EXACT), "--resume")
    assert json.loads((run / "train.json").read_text())["world_size"] == 2
    resumed = _one_process("generator", data, run, resume=True, **EXACT)
    assert resumed.step == STEPS and json.loads((run / "train.json").read_text())["world_size"] == 1
    _assert_same_parameters(exact_generator, run, EXACT_TOLERANCE)
    assert [row.split(",")[0] for row in (run / "log.csv").read_text().splitlines()[1:]] == ["2", "4", "5"]


def _wait_for(condition: Callable[[], bool], processes: list[subprocess.Popen]) -> None:
    """Until ``condition()`` holds; fails at once if a process ended first, and after DEADLINE_S at most."""
    deadline = time.monotonic() + DEADLINE_S
    while not condition():
        ended = [p.args for p in processes if p.poll() is not None]
        assert not ended, f"ended before the condition held: {ended}"
        assert time.monotonic() < deadline, "the condition never held"
        time.sleep(0.1)


@pytest.mark.slow  # torchrun and its ranks start torch again: tens of seconds
def test_a_killed_rank_makes_the_other_exit_with_the_reason(data: Path, tmp_path: Path) -> None:
    """Ranks started as torchrun starts them (the environment), as on two nodes: no agent is there to stop
    rank 0 when rank 1 is killed, so rank 0 itself must notice and exit with a message, not hang."""
    out = tmp_path / "run"
    env = {**os.environ, "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(free_port()), "WORLD_SIZE": "2",
           "OMP_NUM_THREADS": "1"}
    flags = _flags("generator", data, out, 10**6, ckpt_every=1, **FP32)
    logs = [tmp_path / f"rank{r}.err" for r in range(2)]  # files, not pipes: a full pipe would stall a rank
    with logs[0].open("w") as err0, logs[1].open("w") as err1:
        ranks = [subprocess.Popen([str(WAVEDIFF), *flags], env={**env, "RANK": str(r), "LOCAL_RANK": str(r)},
                                  stdout=subprocess.DEVNULL, stderr=f) for r, f in enumerate((err0, err1))]
    try:
        _wait_for(lambda: (out / "latest").is_dir(), ranks)  # both ranks are in the loop
        ranks[1].send_signal(signal.SIGKILL)
        assert ranks[1].wait(timeout=DEADLINE_S) == -signal.SIGKILL
        ranks[0].wait(timeout=DEADLINE_S)
    finally:
        for p in ranks:
            if p.poll() is None:
                p.kill()
                p.wait()
    err = logs[0].read_text()
    assert ranks[0].returncode == 1, err[-2000:]
    assert "rank 0 of 2: another rank stopped answering" in err and "--resume" in err, err[-2000:]


def _children(pid: int) -> list[int]:
    return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def _rank_of(pid: int) -> int | None:
    env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    ranks = [int(v.split(b"=", 1)[1]) for v in env if v.startswith(b"RANK=")]
    return ranks[0] if ranks else None


@pytest.mark.slow
@pytest.mark.skipif(not Path(f"/proc/{os.getpid()}/task/{os.getpid()}/children").exists(),
                    reason="needs /proc/PID/task/PID/children to find the ranks")
def test_under_torchrun_a_killed_rank_ends_the_run(data: Path, tmp_path: Path) -> None:
    """torchrun's agent sees a rank die, stops the others and exits non-zero, naming the rank."""
    out = tmp_path / "run"
    flags = _flags("generator", data, out, 10**6, ckpt_every=1, **FP32)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "--no-python",
           str(WAVEDIFF), *flags]
    log = tmp_path / "torchrun.err"
    with log.open("w") as err:
        agent = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
    try:
        _wait_for(lambda: (out / "latest").is_dir(), [agent])
        victim = next(pid for pid in _children(agent.pid) if _rank_of(pid) == 1)
        os.kill(victim, signal.SIGKILL)
        agent.wait(timeout=DEADLINE_S)
    finally:
        if agent.poll() is None:
            agent.kill()
            agent.wait()
    err = log.read_text()
    assert agent.returncode != 0
    assert "FAILED" in err and "rank      : 1" in err.replace("\t", " "), err[-2000:]
