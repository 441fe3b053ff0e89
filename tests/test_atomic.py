"""Atomic results: a writer SIGKILLed mid-write leaves the old file or the new one,
never a truncated one; its leftover hidden temporary file is ignored by readers."""

import json
import multiprocessing
import os
import random
import time

import pytest
import yaml
from hydra import compose, initialize_config_module

from pirl.io import BackgroundWriter, atomic_write_bytes, load_checkpoint, save_checkpoint, write_json
from pirl.summarize import summarize
from pirl.train import run as train

KILLS = 10
#: Kills go on past KILLS until one has landed mid-write (a loaded machine may need more).
MAX_KILLS = 400
#: Large enough that writing it (and its fsync) takes milliseconds.
PAD = 4_000_000


def _result(which: str) -> dict:
    """An ``eval.json``-like dict, padded to megabytes."""
    summary = {"mean": -0.2, "sem": 0.01, "median": -0.19}
    return {
        "return_paper": summary,
        "return_discounted": summary,
        "episodes": 10,
        "cut_episodes": 0,
        "flow": "bk",
        "agent": "pc",
        "baseline": "physicist",
        "phi": 0.574,
        "seed": 0,
        "which": which,
        "pad": which * PAD,
    }


def _write_forever(path: str, mode: str, payloads: list, first: int, wrote) -> None:
    for k in range(first, 10**9):
        payload = payloads[k % 2]
        if mode == "json":
            write_json(path, payload)
        else:
            atomic_write_bytes(path, payload)
        wrote.set()


@pytest.mark.parametrize("mode", ["json", "bytes"])
def test_killed_writer_leaves_old_or_new_file(tmp_path, mode):
    job = tmp_path / "0"
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(["seed=0"]))
    target = job / "eval.json"
    payloads = [_result("a"), _result("b")]
    if mode == "bytes":
        payloads = [(json.dumps(p) + "\n").encode() for p in payloads]
    write_json(target, _result("a"))
    rng = random.Random(11)
    context = multiprocessing.get_context("fork")  # no re-import: a kill costs milliseconds
    current, seen = "a", {"a"}
    for kill in range(MAX_KILLS):
        if kill >= KILLS and seen == {"a", "b"} and any(p.name.endswith(".tmp") for p in job.iterdir()):
            break
        first = 1 if current == "a" else 0  # the writer's first write replaces the current content
        wrote = context.Event()
        writer = context.Process(target=_write_forever, args=(str(target), mode, payloads, first, wrote))
        started = time.monotonic()
        writer.start()
        # kill at a random moment of the writer's second write (its first took `cycle`): a
        # fixed delay may, on a loaded machine, end before any write or always in the
        # serialisation that precedes one
        assert wrote.wait(60), "the writer wrote nothing in 60 s"
        cycle = time.monotonic() - started
        time.sleep(rng.uniform(0.0, 1.2 * cycle))
        writer.kill()  # SIGKILL
        writer.join()
        assert writer.exitcode == -9
        result = json.loads(target.read_text())  # never truncated: it parses
        assert result in (_result("a"), _result("b"))
        current = result["which"]
        seen.add(current)
    leftovers = [p.name for p in job.iterdir() if p.name.endswith(".tmp")]
    assert leftovers, "no kill landed mid-write: the test did not exercise the rename"
    assert all(name.startswith(".eval.json.") for name in leftovers)
    assert seen == {"a", "b"}
    # Readers open the target's own name only: the leftovers change nothing.
    table = summarize(tmp_path)
    assert "Failed jobs" not in table and "| 1 | -0.20000 ±" in table


def test_every_result_file_is_renamed_into_place(tmp_path, monkeypatch):
    renamed = []
    replace = os.replace

    def recording_replace(src, dst):
        renamed.append((os.path.basename(src), os.path.basename(dst)))
        replace(src, dst)

    monkeypatch.setattr(os, "replace", recording_replace)
    job = tmp_path / "0"
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(["seed=0"]))
    overrides = ["train.episodes=4", "collector.num_envs=4", "flow.horizon=2.0", "eval.episodes=8", "logger=none"]
    with initialize_config_module(config_module="pirl.conf", version_base="1.3"):
        cfg = compose(config_name="train", overrides=[*overrides, "baseline.dtilde=null"])
    train(cfg, job, progress=False)
    summarize(tmp_path)
    names = {dst for _, dst in renamed}
    expected = {"eval.json", "checkpoint.pt", "learning_curve.png", "resolved_config.yaml", "summary.csv", "summary.md"}
    assert expected <= names
    assert all(src.startswith(f".{dst}.") and src.endswith(".tmp") for src, dst in renamed)


def test_the_background_writer_writes_in_order_and_raises_a_failed_write(tmp_path, monkeypatch):
    """Checkpoints written off the loop (population.pt): each write atomic, one at a time,
    in order (the last one lands); a failed write's error reaches the caller at the next
    write or wait, never silently."""
    target = tmp_path / "state.pt"
    with BackgroundWriter() as writer:
        for i in range(20):
            save_checkpoint(target, writer, iteration=i, payload=list(range(1000)))
    assert load_checkpoint(target)["iteration"] == 19
    assert [p.name for p in tmp_path.iterdir()] == ["state.pt"]
    monkeypatch.setattr(os, "fsync", lambda fd: (_ for _ in ()).throw(OSError("disk full")))
    writer = BackgroundWriter()
    writer.write(target, b"x")
    with pytest.raises(OSError, match="disk full"):
        writer.wait()
    with pytest.raises(OSError, match="disk full"), writer:
        writer.write(target, b"y")
    assert load_checkpoint(target)["iteration"] == 19  # the old file, whole
