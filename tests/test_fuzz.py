"""Bad input: malformed and hostile scene, design and campaign files.

Every case must end with exit code 2, one line on stderr naming the problem, no
traceback, and nothing written (no PNG, VTU, store or checkpoint). ``evaluate``
gets bad scenes and bad designs; ``validate`` and the campaign run get bad
campaign files (and campaign files pointing at bad scenes).
"""

import os
import subprocess
import sys

import pytest
import yaml

from campaign.cli import main as cli_main

from helpers import ROOT, config_path

GOOD_SCENE = config_path("scenes", "small.yaml")

#: Hostile YAML shared by every file kind: (name, file content as bytes).
HOSTILE = [
    ("empty", b""),
    ("whitespace", b"   \n\n  \t\n"),
    ("comment only", b"# nothing here\n"),
    ("binary", bytes(range(256)) * 8),
    ("nul bytes", b"name: x\x00\x00\n"),
    ("latin-1", "name: caf\xe9\n".encode("latin-1")),
    ("not yaml", b"{[}: ]: :\n  - - ,\n"),
    ("tab indent", b"domain:\n\tcells_x: 3\n"),
    ("scalar", b"42\n"),
    ("string", b"hello\n"),
    ("list", b"- 1\n- 2\n"),
    ("null", b"~\n"),
    ("python tag", b"!!python/object/apply:os.system ['echo pwned > pwned.txt']\n"),
    ("custom tag", b"!include other.yaml\n"),
    ("deep nesting", b"a: " + b"[" * 5000 + b"]" * 5000 + b"\n"),
    ("billion laughs", b"a: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]\n"
                       b"c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b]\nd: &d [*c, *c, *c, *c, *c, *c, *c, *c, *c]\n"
                       b"e: [*d, *d, *d, *d, *d, *d, *d, *d, *d]\n"),
    ("duplicate anchors", b"x: &a 1\ny: &a 2\nz: *b\n"),
]


def _scene(**changes):
    """A builder of the small scene with ``section__key=value`` changes (lazy: the huge
    cases cost seconds to dump)."""
    return lambda: _scene_bytes(**changes)


def _scene_bytes(**changes):
    with open(GOOD_SCENE, encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    for dotted, value in changes.items():
        node, *path = dotted.split("__")
        target = data
        keys = [node] + path
        for key in keys[:-1]:
            target = target.setdefault(key, {})
        if value is _DELETE:
            target.pop(keys[-1], None)
        else:
            target[keys[-1]] = value
    return yaml.safe_dump(data).encode()


_DELETE = object()


def _huge_list(head, row, count):
    """The small scene with a list section of ``count`` copies of ``row`` replacing its own."""
    key = head.split(b":")[0].decode()
    text = _scene_bytes(**{key: _DELETE})
    return text + head + row * count
NAN, INF = float("nan"), float("inf")

BAD_SCENES = HOSTILE + [
    ("unknown top key", _scene(colour="blue")),
    ("unknown nested key", _scene(domain__cells_z=3)),
    ("missing supports", _scene(supports=_DELETE)),
    ("empty supports", _scene(supports=[])),
    ("missing output", _scene(output=_DELETE)),
    ("cells_x text", _scene(domain__cells_x="ten")),
    ("cells_x float", _scene(domain__cells_x=10.5)),
    ("cells_x bool", _scene(domain__cells_x=True)),
    ("cells_x huge", _scene(domain__cells_x=10**9)),
    ("cells_x zero", _scene(domain__cells_x=0)),
    ("E nan", _scene(material__E=NAN)),
    ("E inf", _scene(material__E=INF)),
    ("E negative", _scene(material__E=-2100.0)),
    ("E list", _scene(material__E=[1.0, 2.0])),
    ("nu 0.5", _scene(material__nu=0.5)),
    ("radius -inf", _scene(domain__cell_radius=-INF)),
    ("support box short", _scene(supports=[{"box": [0, 0, 1], "fix": "xy"}])),
    ("support box nan", _scene(supports=[{"box": [0, 0, NAN, 1], "fix": "xy"}])),
    ("support fix z", _scene(supports=[{"box": [-0.1, -0.3, 2.0, 1.5], "fix": "z"}])),
    ("support misses mesh", _scene(supports=[{"box": [100, 100, 101, 101], "fix": "xy"}])),
    ("huge supports", lambda: _huge_list(b"supports:\n", b"- {box: [-0.1, -0.3, 2.0, 1.5], fix: xy}\n", 5_000)),
    ("input far away", _scene(input__point=[1e6, 0.0])),
    ("input direction zero", _scene(input__direction=[0.0, 0.0])),
    ("input point inf", _scene(input__point=[INF, 0.0])),
    ("obstacle radius nan", _scene(obstacles=[{"center": [1.0, 1.0], "radius": NAN}])),
    ("obstacles mapping", _scene(obstacles={"center": [1.0, 1.0]})),
    ("huge obstacles", lambda: _huge_list(b"obstacles:\n", b"- {center: [1.0, 1.0], radius: 0.1}\n", 5_000)),
    ("quadrature 4", _scene(fidelity__quadrature=4)),
    ("load steps 0", _scene(fidelity__load_steps=0)),
    ("residual tol nan", _scene(fidelity__residual_tol=NAN)),
    ("contact maybe", _scene(effects__contact="maybe")),
    ("friction -1", _scene(effects__friction=-1.0)),
    ("deadline inf", _scene(limits__deadline=INF)),
    ("smoothing text", _scene(smoothing="lots")),
    ("name number", _scene(name=12)),
]

BAD_DESIGNS = HOSTILE + [
    ("missing load", b"masks: []\n"),
    ("unknown key", b"masks: []\nload: 1.0\ncolour: red\n"),
    ("load text", b"masks: []\nload: strong\n"),
    ("load nan", b"masks: []\nload: .nan\n"),
    ("load inf", b"masks: []\nload: -.inf\n"),
    ("load bool", b"masks: []\nload: true\n"),
    ("load list", b"masks: []\nload: [1, 2]\n"),
    ("masks mapping", b"masks: {x: 1}\nload: 1.0\n"),
    ("masks scalar", b"masks: 3\nload: 1.0\n"),
    ("row short", b"masks: [[1, 2, 3, 0]]\nload: 1.0\n"),
    ("row long", b"masks: [[1, 2, 3, 0, 0, 9]]\nload: 1.0\n"),
    ("row text", b"masks: [[1, 2, three, 0, 0]]\nload: 1.0\n"),
    ("row nan", b"masks: [[1, .nan, 3, 0, 0]]\nload: 1.0\n"),
    ("row inf", b"masks: [[.inf, 2, 3, 0, 0]]\nload: 1.0\n"),
    ("radius negative", b"masks: [[1, 2, -3, 0, 0]]\nload: 1.0\n"),
    ("s half", b"masks: [[1, 2, 3, 0.5, 0]]\nload: 1.0\n"),
    ("f one", b"masks: [[1, 2, 3, 1, 1.0]]\nload: 1.0\n"),
    ("too large file", lambda: b"# " + b"x" * (17 * 1024 * 1024) + b"\nmasks: []\nload: 1.0\n"),
]


def _write(path, content):
    if callable(content):
        content = content()
    with open(path, "wb") as fh:
        fh.write(content)
    return str(path)


def _listing(directory):
    return sorted(os.listdir(directory))


def _assert_refused(code, captured, before, directory):
    err = captured.err.strip()
    assert code == 2, f"exit code {code}; stderr: {err!r}"
    assert err and "\n" not in err, f"not one line: {err!r}"
    assert "Traceback" not in captured.err and "Error:" not in err.split(":", 1)[0]
    assert captured.out == ""
    assert _listing(directory) == before, "something was written"


@pytest.mark.parametrize("name,content", BAD_SCENES, ids=[n for n, _ in BAD_SCENES])
def test_evaluate_refuses_a_bad_scene(name, content, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    scene = _write(tmp_path / "scene.yaml", content)
    before = _listing(tmp_path)
    code = cli_main(["evaluate", scene, "--png", "out.png", "--vtu", "out.pvd", "--json"])
    _assert_refused(code, capsys.readouterr(), before, tmp_path)


@pytest.mark.parametrize("name,content", BAD_DESIGNS, ids=[n for n, _ in BAD_DESIGNS])
def test_evaluate_refuses_a_bad_design(name, content, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    design = _write(tmp_path / "design.yaml", content)
    before = _listing(tmp_path)
    code = cli_main(["evaluate", GOOD_SCENE, "--design", design, "--png", "out.png", "--vtu", "out.pvd"])
    _assert_refused(code, capsys.readouterr(), before, tmp_path)


@pytest.mark.parametrize("args", [
    ["--deadline", "nan"], ["--deadline", "-1"], ["--deadline", "inf"],
    ["--load", "nan"], ["--load", "inf"],
    ["--design", "missing.yaml"], ["--design", "."], ["--vtu", "out.vtu"],
], ids=lambda a: " ".join(a))
def test_evaluate_refuses_bad_options(args, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    before = _listing(tmp_path)
    code = cli_main(["evaluate", GOOD_SCENE, "--png", "out.png", *args])
    _assert_refused(code, capsys.readouterr(), before, tmp_path)


def test_evaluate_refuses_a_missing_scene_and_a_directory(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    before = _listing(tmp_path)
    for scene in ("missing.yaml", str(tmp_path)):
        _assert_refused(cli_main(["evaluate", scene]), capsys.readouterr(), before, tmp_path)


# -- campaign files ----------------------------------------------------------------


def _campaign(tmp_path, **changes):
    """A valid campaign (small scene, synthetic evaluator) with top-level changes."""
    data = {
        "version": 1, "name": "fuzz", "seed": 1, "output": "out.h5", "evaluator": "synthetic",
        "chains": dict(CHAINS), "stopping": {"steps": 2},
    }
    for key, value in changes.items():
        if value is _DELETE:
            data.pop(key, None)
        else:
            data[key] = value
    return yaml.safe_dump(data).encode()


CHAINS = {"scenes": [GOOD_SCENE], "targets": [config_path("targets", "kink1_mid_45.yaml")], "replicas": 1}


def _chains(**changes):
    return {**CHAINS, **changes}


def _bad_scene_file(tmp_path):
    return _write(tmp_path / "bad_scene.yaml", _scene(material__E=NAN))


#: (name, builder(tmp_path) -> bytes) of bad campaign files.
BAD_CAMPAIGNS = [(name, (lambda content: lambda tmp: content)(content)) for name, content in HOSTILE] + [
    ("unknown key", lambda tmp: _campaign(tmp, colour="red")),
    ("missing chains", lambda tmp: _campaign(tmp, chains=_DELETE)),
    ("version 2", lambda tmp: _campaign(tmp, version=2)),
    ("seed text", lambda tmp: _campaign(tmp, seed="abc")),
    ("seed nan", lambda tmp: _campaign(tmp, seed=NAN)),
    ("seed inf", lambda tmp: _campaign(tmp, seed=INF)),
    ("evaluator magic", lambda tmp: _campaign(tmp, evaluator="magic")),
    ("steps negative", lambda tmp: _campaign(tmp, stopping={"steps": -5})),
    ("steps nan", lambda tmp: _campaign(tmp, stopping={"steps": NAN})),
    ("replicas huge", lambda tmp: _campaign(tmp, chains=_chains(replicas=10**12))),
    ("replicas text", lambda tmp: _campaign(tmp, chains=_chains(replicas="two"))),
    ("scene missing", lambda tmp: _campaign(tmp, chains=_chains(scenes=[str(tmp / "nope.yaml")]))),
    ("scene bad", lambda tmp: _campaign(tmp, chains=_chains(scenes=[_bad_scene_file(tmp)]))),
    ("scene hostile", lambda tmp: _campaign(tmp, chains=_chains(
        scenes=[_write(tmp / "hostile_scene.yaml", HOSTILE[3][1])]))),
    ("target bad", lambda tmp: _campaign(tmp, chains=_chains(
        targets=[_write(tmp / "bad_target.yaml", b"points: [[0, 0], [.nan, 1]]\n")]))),
    ("scenes empty", lambda tmp: _campaign(tmp, chains=_chains(scenes=[]))),
    ("same scene twice", lambda tmp: _campaign(tmp, chains=_chains(scenes=[GOOD_SCENE] * 2))),
    ("mutation nan", lambda tmp: _campaign(tmp, mutation={"probability": NAN})),
    ("design space inf", lambda tmp: _campaign(tmp, design_space={"load": [-INF, 1.0]})),
    ("output is a directory", lambda tmp: _campaign(tmp, output=str(tmp))),
]
#: Cases a command wrongly accepts today (reported; strict, so a fix shows up).
KNOWN_GAPS = {}


@pytest.mark.parametrize("command", ["validate", "run"])
@pytest.mark.parametrize("name", [n for n, _ in BAD_CAMPAIGNS])
def test_campaign_refuses_a_bad_file(command, name, tmp_path, monkeypatch, capsys, request):
    if (command, name) in KNOWN_GAPS:
        request.applymarker(pytest.mark.xfail(strict=True, reason=KNOWN_GAPS[command, name]))
    monkeypatch.chdir(tmp_path)
    config = _write(tmp_path / "campaign.yaml", dict(BAD_CAMPAIGNS)[name](tmp_path))
    before = _listing(tmp_path)
    argv = [command, config] + (["--serial", "--progress", "quiet"] if command == "run" else [])
    code = cli_main(argv)
    _assert_refused(code, capsys.readouterr(), before, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["design with 100,001 masks", "campaign listing one scene 100,000 times"])
def test_huge_inputs_are_refused_promptly(case, tmp_path, monkeypatch, capsys):
    """Refused (PyYAML parses about 5,000 rows a second here: some 20 s for the design);
    a repeated scene is refused before any listed scene is parsed (seconds, not minutes)."""
    monkeypatch.chdir(tmp_path)
    if case.startswith("design"):
        path = _write(tmp_path / "design.yaml", b"masks:\n" + b"- [1, 2, 3, 0, 0]\n" * 100_001 + b"load: 1.0\n")
        argv = ["evaluate", GOOD_SCENE, "--design", path]
    else:
        path = _write(tmp_path / "campaign.yaml", _campaign(tmp_path, chains=_chains(scenes=[GOOD_SCENE] * 100_000)))
        argv = ["validate", path]
    before = _listing(tmp_path)
    code = cli_main(argv)
    captured = capsys.readouterr()
    _assert_refused(code, captured, before, tmp_path)
    assert ("masks" if case.startswith("design") else "chains.scenes[1]") in captured.err


def test_the_console_script_refuses_bad_input_in_one_line(tmp_path):
    """The same through the installed entry point: no traceback reaches the terminal."""
    design = _write(tmp_path / "design.yaml", b"masks: [[1, .nan, 3, 0, 0]]\nload: 1.0\n")
    config = _write(tmp_path / "campaign.yaml", HOSTILE[3][1])
    for argv in (["evaluate", GOOD_SCENE, "--design", design], ["validate", config], [config]):
        proc = subprocess.run([sys.executable, "-m", "campaign.cli", *argv], cwd=tmp_path, capture_output=True,
                              text=True, timeout=120, env={**os.environ, "PYTHONPATH": ROOT})
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.strip() and "\n" not in proc.stderr.strip() and "Traceback" not in proc.stderr
    assert sorted(os.listdir(tmp_path)) == ["campaign.yaml", "design.yaml"]
