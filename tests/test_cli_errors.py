"""Bad command-line input: one `error: ...` line on stderr and exit status 2, never a traceback."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

import agent.policy
from agent import checkpoint as ckpt
from app.cli import main
from tests.conftest import REPO, TINY_ARGS

SHIPPED = REPO / "checkpoints" / "push-objgrip-futureactual"
GROUP = {"env": "push", "goal": "obj", "relabel": "future", "seed": 0, "episodes": 5}


def spec(tmp_path, content):
    """A sweep spec file holding `content` (JSON-encoded unless it is text or bytes already)."""
    path = tmp_path / "spec.json"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content if isinstance(content, str) else json.dumps(content))
    return ["sweep", str(path)]


def top_spec(tmp_path, **keys):
    """A spec with its output in tmp_path, `keys` added or replacing "out"/"groups" (None: left out)."""
    content = {"out": str(tmp_path / "out"), "groups": [GROUP], **keys}
    return spec(tmp_path, {k: v for k, v in content.items() if v is not None})


def group_spec(tmp_path, **changes):
    return top_spec(tmp_path, groups=[{**GROUP, **changes}])


def run_dir(tmp_path, config=None, metrics=None, name="run"):
    """A run directory with the shipped agent's files, `config`/`metrics` replacing them (None: absent)."""
    d = tmp_path / name
    d.mkdir()
    for file, text in (("config.json", config), ("metrics.jsonl", metrics)):
        if text is not None:
            (d / file).write_text(text if text != "shipped" else (SHIPPED / file).read_text())
    return d


def plot(tmp_path, *runs):
    return ["plot", *map(str, runs), "--out", str(tmp_path / "fig.png")]


def checkpoint(tmp_path, **meta_changes):
    """A copy of the shipped checkpoint whose meta.json has `meta_changes` (weights untouched)."""
    d = tmp_path / "ckpt"
    shutil.copytree(SHIPPED, d)
    meta = json.loads((d / "meta.json").read_text())
    (d / "meta.json").write_text(json.dumps({**meta, **meta_changes}))
    return d


def int_of(tensors):
    return tensors["actor.net.0.weight"].astype(np.int64)


def retensored(tmp_path, change):
    """A copy of the shipped checkpoint whose tensors `change` edits, re-hashed as a writer would."""
    d = tmp_path / "ckpt"
    shutil.copytree(SHIPPED, d)
    tensors, meta = ckpt.read_tensor_dir(d)
    change(tensors)
    ckpt.write_tensor_dir(d, tensors, meta)
    return d


def damaged_meta(tmp_path):
    d = checkpoint(tmp_path)
    (d / "meta.json").write_text("{not json")
    return d


#: case -> (argv builder, the path the error names first (relative to tmp_path; None: no
#: file is at fault), the problem it must state).
SPEC = "spec.json"
CASES = {
    # protoge sweep SPEC
    "sweep-missing-file": (lambda t: ["sweep", str(t / "nope.json")], "nope.json", "cannot read sweep spec"),
    "sweep-not-json": (lambda t: spec(t, "{'out': 1"), SPEC, "not a JSON sweep spec (Expecting property"),
    "sweep-not-utf8": (lambda t: spec(t, b"\xff\xfe{}"), SPEC, "not a JSON sweep spec (not UTF-8 text)"),
    "sweep-nested-too-deeply": (lambda t: spec(t, "[" * 100_000), SPEC, "(nested too deeply)"),
    "sweep-a-list": (
        lambda t: spec(t, [GROUP]),
        SPEC,
        "is a JSON object with 'out' and 'groups', not a list",
    ),
    "sweep-no-out": (lambda t: top_spec(t, out=None), SPEC, "a sweep spec needs 'out'"),
    "sweep-no-groups": (lambda t: top_spec(t, groups=None), SPEC, "a sweep spec needs 'groups'"),
    "sweep-groups-not-a-list": (
        lambda t: top_spec(t, groups=GROUP),
        SPEC,
        "'groups' must be a non-empty list of objects, got {'env': 'push'",
    ),
    "sweep-group-not-an-object": (
        lambda t: top_spec(t, groups=[3]),
        SPEC,
        "group 0 must be an object of axes, got int",
    ),
    "sweep-unknown-key": (lambda t: group_spec(t, sed=1), SPEC, "group 0 has unknown keys ['sed']"),
    "sweep-unknown-top-level-key": (lambda t: top_spec(t, x=1), SPEC, "unknown keys ['x']"),
    "sweep-seed-not-int": (lambda t: group_spec(t, seed="x"), SPEC, "'seed' must be an integer"),
    "sweep-negative-episodes": (
        lambda t: group_spec(t, episodes=-3),
        SPEC,
        "'episodes' must be an integer >= 1 or a list of them, got -3",
    ),
    "sweep-empty-axis": (lambda t: group_spec(t, seed=[]), SPEC, "'seed' is an empty list"),
    "sweep-unknown-env": (lambda t: group_spec(t, env="nope"), SPEC, "unknown env 'nope'"),
    "sweep-unknown-goal-space": (
        lambda t: group_spec(t, goal="nope"),
        SPEC,
        "unknown goal space 'nope' for env 'push'",
    ),
    "sweep-unknown-override": (
        lambda t: group_spec(t, overrides={"hiden": 16}),
        SPEC,
        "unknown override 'hiden'",
    ),
    "sweep-override-wrong-type": (
        lambda t: group_spec(t, overrides={"hidden": "x"}),
        SPEC,
        "override 'hidden' must be an integer, got 'x'",
    ),
    "sweep-overrides-not-object": (
        lambda t: group_spec(t, overrides=[1]),
        SPEC,
        "'overrides' must be an object, got list",
    ),
    "sweep-duplicate-run": (
        lambda t: group_spec(t, seed=[0, 0]),
        SPEC,
        "run push-obj-future-s0 appears twice",
    ),
    "sweep-one-run-in-two-spellings": (  # obj-0.05 is the coarse ball: one run dir, not two
        lambda t: group_spec(t, goal=["obj", "OBJ-0.050"]),
        SPEC,
        "run push-obj-future-s0 appears twice",
    ),
    "sweep-out-not-string": (
        lambda t: top_spec(t, out=5),
        SPEC,
        "'out' must be the sweep's output directory as a string, got 5",
    ),
    # protoge plot RUN... --out X.png
    "plot-missing-path": (lambda t: plot(t, t / "nope"), "nope", "no such file or directory"),
    "plot-run-without-config": (
        lambda t: plot(t, run_dir(t, None, "shipped")),
        "run",
        "not a run directory (no config.json)",
    ),
    "plot-config-not-json": (
        lambda t: plot(t, run_dir(t, "{oops", "shipped")),
        "run",
        "config.json: not JSON",
    ),
    "plot-config-not-object": (
        lambda t: plot(t, run_dir(t, "[1, 2]", "shipped")),
        "run",
        "config.json: a JSON list, not an object",
    ),
    "plot-config-without-env": (
        lambda t: plot(t, run_dir(t, '{"goal": "obj"}', "shipped")),
        "run",
        "config.json: 'env' must be a string, got None",
    ),
    "plot-config-unknown-env": (
        lambda t: plot(t, run_dir(t, '{"env": "x", "goal": "obj", "relabel": "future"}', "shipped")),
        "run",
        "config.json: unknown env 'x'",
    ),
    "plot-metrics-without-usable-line": (
        lambda t: plot(t, run_dir(t, "shipped", 'junk\n[1]\n{"episodes": 5}\n{"test_success": 1}\n')),
        "run",
        "metrics.jsonl: no usable line",
    ),
    "plot-nothing-evaluated": (
        lambda t: plot(t, run_dir(t, "shipped", None)),
        None,
        "nothing to plot: no run among the given paths has an evaluation",
    ),
    "plot-out-not-a-figure": (  # refused before any run is read: this one does not exist
        lambda t: [*plot(t, t / "nope")[:-1], str(t / "fig.txt")],
        "fig.txt",
        "a figure file must end in .png, .svg or .pdf",
    ),
    # protoge eval PATH
    "eval-missing-path": (lambda t: ["eval", str(t / "nope")], "nope", "no such file or directory"),
    "eval-not-a-checkpoint": (
        lambda t: ["eval", str(run_dir(t))],
        "run",
        "not a checkpoint (expected meta.json and weights.safetensors here or in",
    ),
    "eval-meta-not-json": (lambda t: ["eval", str(damaged_meta(t))], "ckpt/meta.json", "not valid JSON"),
    "eval-hidden-beyond-weights": (
        lambda t: ["eval", str(checkpoint(t, hidden=8192))],
        "ckpt/meta.json",
        "hidden=8192, layers=3, obs_dim+goal_dim=31, act_dim=4 need actor.net.0.weight of shape (8192, 31)",
    ),
    "eval-layers-beyond-weights": (
        lambda t: ["eval", str(checkpoint(t, layers=5))],
        "ckpt/meta.json",
        "layers=5, obs_dim+goal_dim=31, act_dim=4 do not fit weights.safetensors: it lacks actor.net.",
    ),
    "eval-act-dim-beyond-weights": (
        lambda t: ["eval", str(checkpoint(t, act_dim=7))],
        "ckpt/meta.json",
        "act_dim=7 need actor.net.9.weight of shape (7, 256), weights.safetensors holds (4, 256)",
    ),
    "eval-stray-tensor": (
        lambda t: ["eval", str(retensored(t, lambda x: x.update({"extra.w": np.zeros(2, np.float32)})))],
        "ckpt/meta.json",
        "weights.safetensors holds extra.w, which a policy does not use",
    ),
    "eval-integer-weights": (
        lambda t: ["eval", str(retensored(t, lambda x: x.update({"actor.net.0.weight": int_of(x)})))],
        "ckpt",
        "actor.net.0.weight is int64, not floating point",
    ),
    "eval-fractional-normalizer-count": (
        lambda t: ["eval", str(retensored(t, lambda x: x.update({"obs_norm.count": np.array([1e-300])})))],
        "ckpt",
        "normalizer count must be a whole number of samples, got 1e-300",
    ),
    # protoge train
    "train-unknown-device": (
        lambda t: ["train", "--device", "nonsense", "--episodes", "1", "--out", str(t / "r")],
        None,
        "device must be cpu, cuda or cuda:N, got 'nonsense'",
    ),
    "train-resume-with-init": (
        lambda t: ["train", "--resume", str(t / "r"), "--init", str(SHIPPED)],
        None,
        "--init applies only to a new run",
    ),
    "train-gamma-out-of-range": (  # the field and its value, not a list of every range
        lambda t: ["train", "--gamma", "1.5", "--episodes", "1", "--out", str(t / "r")],
        None,
        "gamma must be in (0, 1), got 1.5",
    ),
    # protoge lab and ship: refused before a server starts or an evaluation runs
    "lab-token-and-no-token": (
        lambda t: ["lab", "--token", "a" * 32, "--no-token"],
        None,
        "--token and --no-token contradict each other",
    ),
    "lab-runs-is-a-file": (
        lambda t: (t / "afile").write_text("x") and ["lab", "--runs", str(t / "afile")],
        "afile",
        "a file, not a directory (--runs names where runs live)",
    ),
    "ship-into-a-file": (
        lambda t: (t / "afile").write_text("x") and ["ship", str(SHIPPED), "--into", str(t / "afile")],
        "afile",
        "a file, not a directory (--into names where agents live)",
    ),
    "train-out-is-a-file": (
        lambda t: (t / "afile").write_text("x") and ["train", "--episodes", "1", "--out", str(t / "afile")],
        "afile",
        "a file, not a run directory (--out names one)",
    ),
}


def one_error_line(err: str, word: str) -> str:
    lines = err.splitlines()
    assert "Traceback" not in err, err
    assert len(lines) == 1 and lines[0].startswith("error: ") and lines[0] != "error: ", err
    assert word.lower() in lines[0].lower(), err
    return lines[0]


def names_the_file_and_problem(err: str, tmp_path, where: str | None, problem: str) -> None:
    """One error line that starts with the file at fault (if one is) and states `problem`."""
    line = one_error_line(err, problem)
    assert problem in line, line  # exactly, not only ignoring case
    if where is not None:
        assert line.startswith(f"error: {tmp_path / where}: "), line
    else:
        assert str(tmp_path) not in line, line


@pytest.fixture(autouse=True)
def no_sweep_runs(monkeypatch):
    """A spec that is wrongly accepted fails here instead of training in the test."""

    def refuse(*args, **kwargs):
        raise AssertionError("load_spec accepted a bad spec")

    monkeypatch.setattr("app.sweep.run_sweep", refuse)


@pytest.mark.parametrize("case", CASES, ids=str)
def test_bad_input_gives_one_error_line_and_exit_2(case, tmp_path, capsys):
    make_argv, where, problem = CASES[case]
    argv = make_argv(tmp_path)
    capsys.readouterr()
    assert main(argv) == 2
    out, err = capsys.readouterr()
    names_the_file_and_problem(err, tmp_path, where, problem)
    assert out == ""


@pytest.mark.parametrize(
    "argv, word",
    [
        (["bogus"], "invalid choice"),
        (["train", "--out"], "expected one argument"),
        (["train", "--episodes", "many"], "--episodes: expected a whole number, got 'many'"),
        (["eval", "x", "--episodes", "1.5"], "--episodes: expected a whole number, got '1.5'"),
        (["train", "--overlap", "maybe"], "true or false"),
        (["eval"], "required"),
        # gymnasium would raise deep in a reset
        (["eval", "x", "--seed", "-1"], "--seed: must be at least 0, got -1"),
        (["ship", "x", "--seed", "-2"], "--seed: must be at least 0, got -2"),
        (["train", "--seed", "-1"], "--seed: must be at least 0, got -1"),
        (["sweep", "x.json", "--workers", "0"], "--workers: must be at least 1, got 0"),
        (["sweep", "x.json", "--kept", "docs/curvs"], "--kept: 'docs/curvs' is not a directory"),
        (["lab", "--port", "99999"], "--port: must be in [0, 65535], got 99999"),
        (
            ["lab", "--prot", "8000"],
            "protoge lab: unrecognized arguments: --prot 8000 (see protoge lab --help)",
        ),
    ],
)
def test_a_bad_command_line_is_one_line_too(argv, word, capsys):
    """argparse's own errors: one `error:` line and exit 2, not usage text plus an error."""
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    one_error_line(capsys.readouterr().err, word)


def test_metrics_lines_that_are_not_evaluations_are_skipped(tmp_path, capsys):
    good = (SHIPPED / "metrics.jsonl").read_text()
    run = run_dir(tmp_path, "shipped", 'junk\n[1]\n{"episodes": 5}\n' + good + '{"test_success": 1}\n{"epi')
    assert main(plot(tmp_path, run)) == 0
    curves = json.loads(capsys.readouterr().out)["curves"]
    assert curves["push OBJGRIP-fa"]["seeds"] == 1
    assert (tmp_path / "fig.png").stat().st_size > 1000


def test_plot_writes_the_format_its_out_names(tmp_path, capsys):
    run = run_dir(tmp_path, "shipped", "shipped")
    svg, pdf = tmp_path / "fig.svg", tmp_path / "fig.PDF"
    assert main([*plot(tmp_path, run)[:-1], str(svg)]) == 0
    assert main([*plot(tmp_path, run)[:-1], str(pdf)]) == 0
    assert svg.read_bytes().lstrip().startswith(b"<?xml") and b"<svg" in svg.read_bytes()
    assert pdf.read_bytes().startswith(b"%PDF")
    again = tmp_path / "again.svg"
    assert main([*plot(tmp_path, run)[:-1], str(again)]) == 0
    assert again.read_bytes() == svg.read_bytes()  # no date stamped in: a redraw is the same file


def test_eval_checks_sizes_against_the_weights_before_building_the_net(tmp_path, capsys, monkeypatch):
    built = []

    class RecordingActor(agent.policy.Actor):
        def __init__(self, in_dim, act_dim, hidden=512, layers=3):
            super().__init__(in_dim, act_dim, hidden, layers)
            built.append((hidden, next(self.parameters()).device.type))

    monkeypatch.setattr(agent.policy, "Actor", RecordingActor)
    assert main(["eval", str(checkpoint(tmp_path, hidden=8192))]) == 2
    line = one_error_line(capsys.readouterr().err, "actor.net.0.weight")
    assert "(8192, 31)" in line and "(256, 31)" in line
    assert built == [(8192, "meta")]  # shapes only: no 8192-wide net in memory


@pytest.mark.parametrize(
    "case", ["sweep-a-list", "plot-config-not-json", "eval-hidden-beyond-weights"], ids=str
)
def test_the_real_entry_point_prints_only_the_error(case, tmp_path):
    # In-process calls miss what imports and interpreter shutdown print; one real process per command.
    make_argv, where, problem = CASES[case]
    proc = subprocess.run(
        [sys.executable, "-m", "app.cli", *make_argv(tmp_path)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    names_the_file_and_problem(proc.stderr, tmp_path, where, problem)
    assert proc.stdout == ""


@pytest.mark.parametrize(
    "host, port, word",
    [
        ("nonexistent.invalid", 8080, "cannot bind 'nonexistent.invalid'"),
        ("10.255.255.1", 8080, "cannot bind 10.255.255.1:8080"),  # not an address of this machine
        ("127.0.0.1", 70000, "port 70000 is out of range"),
    ],
)
def test_an_address_the_lab_cannot_listen_on_is_refused_before_viser_hangs_on_it(host, port, word):
    from app.server import check_bind

    with pytest.raises(ValueError, match=word.replace(".", r"\.").replace("(", r"\(")):
        check_bind(host, port)


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost", "0.0.0.0", "::", ""])
def test_the_addresses_the_lab_could_always_bind_still_pass(host):
    from app.server import check_bind

    check_bind(host, 0)  # "" is every interface to asyncio, as it was before the check


def test_a_taken_port_passes_the_check_for_viser_to_move_past(tmp_path):
    import socket

    from app.server import check_bind

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        check_bind("127.0.0.1", taken.getsockname()[1])  # no error: viser takes the next free port


def test_an_eval_out_that_cannot_be_written_names_that_path_and_keeps_the_result(tmp_path, capsys):
    taken = tmp_path / "a-directory"
    taken.mkdir()
    argv = [
        "eval",
        str(REPO / "checkpoints" / "reach-grip-futureactual"),
        "--episodes",
        "2",
        "--out",
        str(taken),
    ]
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert json.loads(out)["episodes"] == 2  # printed before the write failed: nothing lost
    one_error_line(err, f"({taken})")
    assert list(tmp_path.iterdir()) == [taken]  # and no temp file left beside it


def test_the_train_bar_times_only_episodes_that_learn(tmp_path, monkeypatch, capsys):
    """The warm-up takes no gradient steps and runs far faster: its own bar goes away, and
    the bar whose rate and time left a user reads starts where learning does. A resumed
    run that has learned already shows that bar from the start."""
    import tqdm

    bars = []

    class Bar:
        def __init__(self, **kwargs):
            self.kwargs, self.n, self.closed = kwargs, kwargs["initial"], False
            bars.append(self)

        def update(self, n):
            self.n += n

        def set_postfix(self, **kwargs):
            pass

        def close(self):
            self.closed = True

    monkeypatch.setattr(tqdm, "tqdm", Bar)
    run = str(tmp_path / "run")
    tiny = [*TINY_ARGS, "--threads", "1"]
    assert main(["train", "--env", "reach", "--episodes", "6", "--out", run, *tiny]) == 0
    warm, learning = bars
    assert warm.kwargs["desc"].endswith("(warm-up)") and not warm.kwargs["leave"] and warm.closed
    assert warm.kwargs["initial"] == 0
    assert learning.kwargs["leave"] and "warm-up" not in learning.kwargs["desc"]
    assert learning.kwargs["initial"] == 4  # two batches of 2 envs: the warm-up, then the first that learned
    assert learning.n == 6 and learning.closed
    bars.clear()
    assert main(["train", "--resume", run, "--episodes", "8"]) == 0
    (resumed,) = bars
    assert "warm-up" not in resumed.kwargs["desc"] and resumed.kwargs["initial"] == 6
