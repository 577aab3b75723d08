"""The run directory's rules (norml.run_dir): config.json, metrics.jsonl's crash rules, seeds, checkpoints."""

import json

import pytest

from norml import run_dir
from norml.config import TrainConfig
from norml.errors import NormlError
from norml.run_dir import CheckpointError, RunDirError


def _rows(n, start=1):
    return [{"iteration": i, "pre_return": -float(i), "post_return": -i / 2} for i in range(start, start + n)]


def _write_metrics(path, text):
    path.mkdir(parents=True, exist_ok=True)
    (path / run_dir.METRICS).write_text(text)


def _lines(rows):
    return "".join(json.dumps(r) + "\n" for r in rows)


def test_errors_are_user_errors():
    assert issubclass(RunDirError, NormlError) and issubclass(RunDirError, ValueError)
    assert issubclass(CheckpointError, NormlError)


# ---------------------------------------------------------------------------------- config.json
def test_config_round_trip_with_versions(tmp_path):
    config = TrainConfig(env="point-sparse", algo="maml", iterations=7, seed=3)
    run_dir.write_config(tmp_path, config)
    assert run_dir.is_run(tmp_path)
    meta = json.loads((tmp_path / "config.json").read_text())
    assert meta["config"] == config.to_dict()
    assert {"norml_version", "jax_version", "versions", "python", "platform", "backend"} <= set(meta)
    assert set(meta["versions"]) == set(run_dir.RECORDED_PACKAGES)
    assert run_dir.read_config(tmp_path) == config
    assert run_dir.read_metadata(tmp_path) == meta


@pytest.mark.parametrize(
    "text, words",
    [
        (None, "cannot read config.json"),
        ("{not json", "config.json is not valid JSON"),
        ('{"versions": {}}', 'config.json has no "config" object'),
        ('{"config": {"iterations": -1}}', "config.json holds an invalid config"),
    ],
)
def test_unusable_config_is_a_one_line_run_dir_error(tmp_path, text, words):
    if text is not None:
        (tmp_path / "config.json").write_text(text)
    with pytest.raises(RunDirError, match=words) as info:
        run_dir.read_config(tmp_path)
    assert str(tmp_path) in str(info.value) and "\n" not in str(info.value)


def test_prepare_refuses_a_directory_holding_a_run(tmp_path):
    assert run_dir.prepare(tmp_path / "new", force=False) == tmp_path / "new"
    run_dir.write_config(tmp_path, TrainConfig())
    with pytest.raises(RunDirError, match="already holds a run"):
        run_dir.prepare(tmp_path, force=False)
    assert run_dir.prepare(tmp_path, force=True) == tmp_path


# ---------------------------------------------------------------------------------- metrics.jsonl
def test_metrics_round_trip(tmp_path):
    run_dir.start_metrics(tmp_path)
    run_dir.append_metrics(tmp_path, _rows(3))
    run_dir.append_metrics(tmp_path, _rows(2, start=4))
    assert run_dir.read_metrics(tmp_path) == _rows(5)


def test_a_cut_last_line_ends_the_rows(tmp_path):
    full = _lines(_rows(4))
    _write_metrics(tmp_path, full + full.splitlines()[0][:17])  # the crash cut the fifth row
    assert run_dir.read_metrics(tmp_path) == _rows(4)
    _write_metrics(tmp_path, full + "\0\0\0")  # a tail of zeros after a power cut
    assert run_dir.read_metrics(tmp_path) == _rows(4)


def test_a_garbled_middle_line_is_an_error_naming_it(tmp_path):
    rows = _lines(_rows(4)).splitlines()
    rows[1] = rows[1][:-3]
    _write_metrics(tmp_path, "\n".join(rows) + "\n")
    with pytest.raises(RunDirError, match="metrics.jsonl line 2 is not valid JSON"):
        run_dir.read_metrics(tmp_path)
    # up to iteration 1 it does not matter: everything after it is dropped
    assert run_dir.read_metrics(tmp_path, upto=1) == _rows(1)


def test_a_row_without_an_integer_iteration_is_an_error(tmp_path):
    _write_metrics(tmp_path, _lines(_rows(1)) + '{"pre_return": 1.0}\n' + _lines(_rows(1, start=2)))
    with pytest.raises(RunDirError, match='metrics.jsonl line 2 has no integer "iteration"'):
        run_dir.read_metrics(tmp_path)


def test_missing_metrics_is_an_error(tmp_path):
    with pytest.raises(RunDirError, match="cannot read metrics.jsonl"):
        run_dir.read_metrics(tmp_path)


def test_rows_beyond_an_iteration_are_dropped_and_resume_cuts_the_file(tmp_path):
    _write_metrics(tmp_path, _lines(_rows(7)) + '{"iteration": 8, "pre_')
    assert run_dir.read_metrics(tmp_path, upto=5) == _rows(5)
    assert run_dir.metrics_for_resume(tmp_path, 5) == _rows(5)
    assert (tmp_path / "metrics.jsonl").read_text() == _lines(_rows(5))
    with pytest.raises(RunDirError, match="has 5 rows for a checkpoint at iteration 6"):
        run_dir.metrics_for_resume(tmp_path, 6)
    with pytest.raises(RunDirError, match="has 0 rows for a checkpoint at iteration 2"):
        run_dir.metrics_for_resume(tmp_path / "empty", 2)


# ---------------------------------------------------------------------------------- checkpoints
def _fake_checkpoint(path, iteration, latest=True):
    step = run_dir.step_dir(path, iteration)
    step.mkdir(parents=True)
    for name in run_dir.CHECKPOINT_FILES:
        (step / name).write_text("{}")
    if latest:
        run_dir.set_latest(path, step.name)
    return step


def test_latest_iteration_and_checkpoint_dirs(tmp_path):
    assert run_dir.reached(tmp_path) is None and not run_dir.has_checkpoint(tmp_path)
    with pytest.raises(CheckpointError, match="no checkpoint in"):
        run_dir.checkpoint_dir(tmp_path)
    _fake_checkpoint(tmp_path, 5)
    ten = _fake_checkpoint(tmp_path, 10)
    (run_dir.checkpoints_dir(tmp_path) / "step_000015").mkdir()  # incomplete: not counted
    (run_dir.checkpoints_dir(tmp_path) / "step_x").mkdir()
    assert run_dir.available(tmp_path) == [5, 10] and run_dir.reached(tmp_path) == 10
    assert run_dir.checkpoint_dir(tmp_path) == ten
    assert run_dir.checkpoint_dir(tmp_path, 5) == run_dir.step_dir(tmp_path, 5)
    with pytest.raises(CheckpointError, match=r"no checkpoint at iteration 7 \(available: 5, 10\)"):
        run_dir.checkpoint_dir(tmp_path, 7)
    run_dir.set_latest(tmp_path, "step_000099")
    with pytest.raises(CheckpointError, match="points to a missing checkpoint"):
        run_dir.checkpoint_dir(tmp_path)
    with pytest.raises(CheckpointError, match=r"run directory '.*nowhere' does not exist"):
        run_dir.checkpoint_dir(tmp_path / "nowhere", 5)
    (tmp_path / "a_file").write_text("")
    with pytest.raises(CheckpointError, match=r"run directory '.*a_file' is not a directory"):
        run_dir.checkpoint_dir(tmp_path / "a_file")


def _checkpoint_files(iteration):
    return {"arrays.npz": b"arrays of %d" % iteration, "meta.json": b'{"iteration": %d}' % iteration}


def _names(path):
    return sorted(p.name for p in run_dir.checkpoints_dir(path).iterdir())


def test_write_checkpoint_publishes_moves_latest_and_prunes(tmp_path):
    for i in (10, 20, 30):
        step = run_dir.write_checkpoint(tmp_path, i, _checkpoint_files(i), keep=2)
        assert step == run_dir.step_dir(tmp_path, i) == run_dir.checkpoint_dir(tmp_path)
        assert {p.name: p.read_bytes() for p in step.iterdir()} == _checkpoint_files(i)
    assert _names(tmp_path) == ["latest", "step_000020", "step_000030"]  # the newest 2, nothing temporary
    assert run_dir.available(tmp_path) == [20, 30] and run_dir.reached(tmp_path) == 30
    # a re-run of an iteration (after a resume) replaces its checkpoint whole
    again = run_dir.write_checkpoint(tmp_path, 30, {"meta.json": b"{}", "arrays.npz": b"new"}, keep=2)
    assert {p.name: p.read_bytes() for p in again.iterdir()} == {"meta.json": b"{}", "arrays.npz": b"new"}
    run_dir.write_checkpoint(tmp_path, 40, _checkpoint_files(40), keep=0)  # keep <= 0: nothing pruned
    assert run_dir.available(tmp_path) == [20, 30, 40]


def test_a_failed_checkpoint_write_publishes_nothing_and_keeps_latest(tmp_path, monkeypatch):
    import errno
    import os

    real_write = run_dir.write_file

    def full_disk(path, data):
        if path.name == "meta.json":
            real_write(path, data[: len(data) // 2])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        real_write(path, data)

    monkeypatch.setattr(run_dir, "write_file", full_disk)
    with pytest.raises(RunDirError, match=r"iteration 10 in .*: no space left on device; there is no checkpoint yet"):
        run_dir.write_checkpoint(tmp_path, 10, _checkpoint_files(10))
    assert _names(tmp_path) == [] and not run_dir.has_checkpoint(tmp_path)
    monkeypatch.setattr(run_dir, "write_file", real_write)
    run_dir.write_checkpoint(tmp_path, 10, _checkpoint_files(10))
    monkeypatch.setattr(run_dir, "write_file", full_disk)
    stays = r"iteration 20 in .*: no space left on device; the previous checkpoint \(step_000010\) stays current"
    with pytest.raises(RunDirError, match=stays):
        run_dir.write_checkpoint(tmp_path, 20, _checkpoint_files(20))
    assert _names(tmp_path) == ["latest", "step_000010"] and run_dir.checkpoint_dir(tmp_path).name == "step_000010"
    # the pointer cannot move: the checkpoint written for it is not left to count as one
    monkeypatch.setattr(run_dir, "write_file", real_write)

    def no_pointer(path, step):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(run_dir, "set_latest", no_pointer)
    with pytest.raises(RunDirError, match=stays):
        run_dir.write_checkpoint(tmp_path, 20, _checkpoint_files(20))
    assert _names(tmp_path) == ["latest", "step_000010"] and run_dir.available(tmp_path) == [10]


def test_a_run_dir_writes_each_entrys_checkpoint_in_the_writer_only(tmp_path):
    run = run_dir.RunDir(tmp_path / "run", [0, 1])
    with run.held():
        assert run.save_checkpoint(1, 5, _checkpoint_files(5), keep=1) == run_dir.step_dir(run.dirs[1], 5)
        run.save_checkpoint(1, 6, _checkpoint_files(6), keep=1)
    assert not run_dir.checkpoints_dir(run.dirs[0]).exists() and run_dir.available(run.dirs[1]) == [6]
    reader = run_dir.RunDir(tmp_path / "other")
    with reader.held(writer=False):
        assert reader.save_checkpoint(0, 5, _checkpoint_files(5)) is None
    assert not (tmp_path / "other").exists()


# ---------------------------------------------------------------------------------- seeds
def test_seed_discovery(tmp_path):
    assert run_dir.seed_dir(tmp_path, 3) == tmp_path / "seed_3"
    assert run_dir.seeds(tmp_path) is None  # a single run
    for s in (10, 2, 0):
        run_dir.seed_dir(tmp_path, s).mkdir()
    (tmp_path / "seed_notes.txt").write_text("a file, not a seed")
    assert run_dir.seeds(tmp_path) == [0, 2, 10]
    (tmp_path / "seed_best").mkdir()
    with pytest.raises(RunDirError, match=r"seed directories with bad names: seed_best \(expected seed_<integer>\)"):
        run_dir.seeds(tmp_path)
    run_dir.checkpoints_dir(tmp_path).mkdir()  # a run of its own: its seed_* are not seeds
    assert run_dir.seeds(tmp_path) is None


def test_align_seeds_points_every_seed_at_the_newest_common_checkpoint(tmp_path):
    for s, steps in ((0, (5, 10, 15)), (1, (5, 10))):
        for i in steps:
            _fake_checkpoint(run_dir.seed_dir(tmp_path, s), i)
    assert run_dir.align_seeds(tmp_path, [0, 1]) == 10
    assert {run_dir.checkpoint_dir(run_dir.seed_dir(tmp_path, s)).name for s in (0, 1)} == {"step_000010"}
    _fake_checkpoint(run_dir.seed_dir(tmp_path, 2), 15)
    with pytest.raises(RunDirError, match="no checkpoint iteration common to all seeds"):
        run_dir.align_seeds(tmp_path, [0, 1, 2])


def test_a_filesystem_without_flock_trains_unlocked_with_a_warning(tmp_path, monkeypatch):
    import errno
    import fcntl

    def no_locks(fd, operation):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_locks)
    warning = pytest.warns(RuntimeWarning, match="cannot lock run directory .*no locks available")
    with warning, run_dir.locked(tmp_path / "run") as path:
        assert path.is_dir()


# ---------------------------------------------------------------------------------- RunDir
def test_a_run_dir_checks_locks_and_starts_a_new_run_once(tmp_path, monkeypatch):
    prepared = []
    real_prepare = run_dir.prepare
    monkeypatch.setattr(run_dir, "prepare", lambda path, force: prepared.append(path) or real_prepare(path, force))
    run = run_dir.RunDir(tmp_path / "run", [0, 1])
    assert run.dirs == [tmp_path / "run" / "seed_0", tmp_path / "run" / "seed_1"]
    with run.held():
        assert prepared == run.dirs  # each seed directory checked once
        for path in run.dirs:
            with pytest.raises(RunDirError, match="in use by another training"), run_dir.locked(path):
                pass
        run.start([TrainConfig(seed=0), TrainConfig(seed=1)])
        run.append_metrics(1, _rows(2))
    assert [run_dir.read_config(p).seed for p in run.dirs] == [0, 1]
    assert run_dir.read_metrics(run.dirs[0]) == [] and run_dir.read_metrics(run.dirs[1]) == _rows(2)
    refused = pytest.raises(RunDirError, match="already holds a run; choose another --out or pass --force")
    with refused, run_dir.RunDir(tmp_path / "run", [0, 1]).held():
        pass
    with run_dir.RunDir(tmp_path / "run", [0, 1], force=True).held():
        pass


def test_a_reading_process_touches_nothing(tmp_path):
    run = run_dir.RunDir(tmp_path / "run")
    with run.held(writer=False):
        run.start([TrainConfig()])
        run.append_metrics(0, _rows(1))
    assert not (tmp_path / "run").exists()


def test_an_existing_multi_seed_run_resumes_its_seeds_from_their_common_checkpoint(tmp_path):
    for s, steps in ((0, (5, 10)), (1, (5,))):
        for i in steps:
            _fake_checkpoint(run_dir.seed_dir(tmp_path, s), i)
    run = run_dir.RunDir.existing(tmp_path)
    assert run.resume and run.seeds == [0, 1]
    with run.held():
        assert [run.checkpoint_to_resume(i).name for i in (0, 1)] == ["step_000005", "step_000005"]
    with pytest.raises(RunDirError, match="is a new run: there is nothing to resume"):
        run_dir.RunDir(tmp_path / "new").checkpoint_to_resume(0)
