"""Hostile files and names (runtime/files.py): every file the project reads is checked
before it is read, every name before it becomes a path component. Each case is refused
with exit status 2 and one message naming the file (or key) and the rule, before any
process starts, and nothing is written: no run directory, nothing anywhere under the
test's directory (the current directory of every command here)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from conftest import PAPER
from cpf.cli import main
from runtime.errors import ConfigError

PARENT = PAPER / "strategy2-event.toml"


def tree(root: Path) -> set[str]:
    """Every path under ``root`` (symbolic links not followed)."""
    out = set()
    for folder, dirs, files in os.walk(root):
        for name in dirs + files:
            out.add(os.path.relpath(os.path.join(folder, name), root))
    return out


def scenario(folder: Path, text: str = "", name: str = "s.toml") -> Path:
    path = folder / name
    path.write_text(f'base = "{PARENT}"\n{text}')
    return path


def big(path: Path, size: int) -> Path:
    with path.open("wb") as f:
        f.truncate(size)           # sparse: never read, refused by its size
    return path


def loop(folder: Path) -> Path:
    (folder / "loop-a.toml").symlink_to(folder / "loop-b.toml")
    (folder / "loop-b.toml").symlink_to(folder / "loop-a.toml")
    return folder / "loop-a.toml"


def signing(folder: Path, key_file: str) -> Path:
    return scenario(folder, f'[mavlink.signing]\nenabled = true\ncompanion_key_file = "{key_file}"\n')


def zenoh_files(folder: Path, directory) -> Path:
    return scenario(folder, f'[zenoh]\nauth = "files"\ncredentials_dir = "{directory}"\n')


def named(folder: Path, name: str) -> Path:
    return scenario(folder, f'[run]\nname = "{name}"\n')


def based_on(folder: Path, base: str) -> Path:
    (folder / "s.toml").write_text(f'base = "{base}"\n')
    return folder / "s.toml"


def fifo(folder: Path) -> Path:
    os.mkfifo(folder / "fifo.toml")
    return folder / "fifo.toml"


def directory(folder: Path) -> Path:
    (folder / "dir.toml").mkdir()
    return folder / "dir.toml"


def deep(folder: Path) -> Path:
    path = folder / "deep.toml"
    path.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    return path


def cycle(folder: Path) -> Path:
    (folder / "a.toml").write_text('base = "b.toml"\n')
    (folder / "b.toml").write_text('base = "a.toml"\n')
    return folder / "a.toml"


def loop_as_base(folder: Path) -> Path:
    loop(folder)
    return based_on(folder, "loop-a.toml")


def vehicle_dev_zero(folder: Path) -> Path:
    """The paper's fleet with vehicle 1's model file /dev/zero."""
    text = (PAPER / "common.toml").read_text().replace(
        '"../vehicles/sirene.toml"', f'"{PAPER.parent / "vehicles" / "sirene.toml"}"')
    (folder / "s.toml").write_text(text.replace(f'"{PAPER.parent / "vehicles" / "sirene.toml"}"',
                                                '"/dev/zero"', 1))
    return folder / "s.toml"


def big_key(folder: Path) -> Path:
    big(folder / "big.key", 2**20)
    return signing(folder, "big.key")


# case -> (make the input in a folder, returning the scenario; the words of the one
# message; the node commands that read what it spoils)
NODES = ("plant", "autopilot", "router")
KEYED = ("plant", "autopilot")              # the router signs no MAVLink link
ZENOH = ("autopilot", "router")             # the paper's plants use no Zenoh session
CASES = {
    "dev-zero": (lambda d: Path("/dev/zero"),
                 ["scenario file /dev/zero", "is a character device, not a regular file"], NODES),
    "dev-zero-as-base": (lambda d: based_on(d, "/dev/zero"),
                         ["s.toml: 'base' = '/dev/zero': scenario file /dev/zero: is a "
                          "character device"], NODES),
    "fifo": (fifo, ["fifo.toml", "is a FIFO (named pipe), not a regular file"], NODES),
    "directory": (directory, ["dir.toml", "is a directory, not a regular file"], NODES),
    "10-MB-file": (lambda d: big(d / "big.toml", 10 * 2**20),
                   ["big.toml", "is 10485760 bytes; a scenario file may have at most 4 MiB"],
                   NODES),
    "5000-deep-array": (deep, ["deep.toml", "nest more than 32 levels deep"], NODES),
    "symlink-loop": (loop, ["loop-a.toml", "is a symbolic link loop"], NODES),
    "symlink-loop-as-base": (loop_as_base, ["s.toml: 'base' = 'loop-a.toml'", "loop-a.toml: is "
                                            "a symbolic link loop"], NODES),
    "base-cycle": (cycle, ["'base' cycle", "a.toml -> ", "b.toml -> ",
                           "a.toml: a file may appear once in a base chain"], NODES),
    "vehicle-file-dev-zero": (vehicle_dev_zero, ["vehicles[0].model = '/dev/zero'",
                                                 "vehicle file /dev/zero: is a character device"],
                              NODES),
    "name-dot-dot-slash": (lambda d: named(d, "../../../../elsewhere/x"),
                           ["run.name = '../../../../elsewhere/x'", "without '..'"], NODES),
    "name-1000-chars": (lambda d: named(d, "n" * 1000),
                        ["run.name = 'nnnn", "is 1000 characters long; at most 64"], NODES),
    "name-not-printable": (lambda d: named(d, "bell\\u0007name"),
                           ["run.name = 'bell\\x07name'", "letters, digits"], NODES),
    "credentials-dir-etc": (lambda d: zenoh_files(d, "/etc"),
                            ["zenoh.credentials_dir = '/etc'", "/etc has no ", ".cred"], ZENOH),
    "credentials-dir-a-file": (lambda d: zenoh_files(d, PARENT),
                               ["zenoh.credentials_dir", "is a regular file, not a directory"],
                               ZENOH),
    "key-file-dev-zero": (lambda d: signing(d, "/dev/zero"),
                          ["mavlink.signing.companion_key_file = '/dev/zero'",
                           "key file /dev/zero: is a character device"], KEYED),
    "key-file-1-MB": (big_key, ["mavlink.signing.companion_key_file = 'big.key'",
                                "is 1048576 bytes; a key file may have at most 4 KiB"], KEYED),
    "key-file-missing": (lambda d: signing(d, "nope.key"),
                         ["mavlink.signing.companion_key_file = 'nope.key'",
                          "key file not found:", "nope.key"], KEYED),
}


@pytest.fixture
def place(tmp_path, monkeypatch):
    """(folder for the inputs, the current directory four levels below it: a name that
    climbs out of runs/ would land in tmp_path)."""
    cwd = tmp_path / "a" / "b" / "c" / "d"
    cwd.mkdir(parents=True)
    monkeypatch.chdir(cwd)
    inputs = tmp_path / "in"
    inputs.mkdir()
    return inputs, cwd


def refused(capsys, code: int, words, before: set[str], root: Path) -> None:
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("error:") == 1 and "Traceback" not in err and "recursion" not in err, err
    for w in words:
        assert w in err, (w, err)
    assert tree(root) == before, "something was written"


@pytest.mark.parametrize("case", sorted(CASES))
def test_cpf_run_refuses_before_anything_starts_and_writes_nothing(place, capsys, case):
    inputs, cwd = place
    make, words, _ = CASES[case]
    path = make(inputs)
    root = inputs.parent
    before = tree(root)
    code = main(["run", str(path), "--quiet"])          # default mode (lockstep), default --out
    refused(capsys, code, words, before, root)
    assert not (cwd / "runs").exists()


@pytest.mark.parametrize("case,role", [(c, r) for c in sorted(CASES) for r in CASES[c][2]])
def test_a_node_command_refuses_before_it_starts_and_writes_nothing(place, capsys, handlers,
                                                                    case, role):
    inputs, cwd = place
    make, words, _ = CASES[case]
    path = make(inputs)
    root = inputs.parent
    before = tree(root)
    code = main([role, "--scenario", str(path), *(["--vehicle", "1"] if role != "router" else [])])
    refused(capsys, code, words, before, root)
    assert not (cwd / "runs").exists()


@pytest.mark.parametrize("case", ["dev-zero", "fifo", "10-MB-file", "5000-deep-array",
                                  "symlink-loop"])
def test_a_hostile_sweep_file_is_refused_and_nothing_runs(place, capsys, case):
    inputs, cwd = place
    path = CASES[case][0](inputs)
    words = [w.replace("scenario file", "sweep file") for w in CASES[case][1]]
    before = tree(inputs.parent)
    refused(capsys, main(["sweep", "--file", str(path), "--quiet"]), words, before, inputs.parent)
    assert not (cwd / "runs").exists()


def test_a_hostile_scenario_named_by_a_sweep_is_refused(place, capsys):
    inputs, cwd = place
    (inputs / "sweep.toml").write_text('scenario = "/dev/zero"\nseeds = "1-2"\n')
    before = tree(inputs.parent)
    refused(capsys, main(["sweep", "--file", str(inputs / "sweep.toml"), "--quiet"]),
            ["scenario file /dev/zero", "character device"], before, inputs.parent)


def test_good_keys_and_credentials_pass_the_checks(tmp_path):
    from comms.mavlink_signing import generate_key_file
    from comms.zenoh_auth import generate
    from runtime.config import load_scenario
    from sil.runner.nodes import check_secret_files

    generate(tmp_path / "cred", [1, 2, 3])
    generate_key_file(tmp_path / "c.key")
    path = scenario(tmp_path, '[zenoh]\nauth = "files"\ncredentials_dir = "cred"\n'
                              '[mavlink.signing]\nenabled = true\ncompanion_key_file = "c.key"\n')
    loaded = load_scenario(path)
    for role in (None, "plant", "autopilot", "router"):
        check_secret_files(loaded, role, 1)
    # a dictionary that leaves a user out, a .cred for someone else: named, no password shown
    (tmp_path / "cred" / "users.txt").write_text("router:pw-router-secret\n")
    with pytest.raises(ConfigError, match="users.txt has no line for vehicle-1") as err:
        check_secret_files(loaded, "router")
    assert "secret" not in str(err.value)
    (tmp_path / "cred" / "vehicle-1.cred").write_text("vehicle-2:pw-secret\n")
    with pytest.raises(ConfigError, match="vehicle-1.cred is not 'user:password' for vehicle-1"):
        check_secret_files(loaded, "autopilot", 1)


def test_a_credential_file_swapped_for_a_device_is_refused(tmp_path):
    from comms.zenoh_auth import CredentialsError, credential
    (tmp_path / "vehicle-1.cred").symlink_to("/dev/zero")
    with pytest.raises(CredentialsError, match="vehicle-1.cred: is a character device"):
        credential(tmp_path, "vehicle-1")


def test_default_directories_stay_inside_runs(tmp_path, monkeypatch):
    from runtime.config import load_scenario
    from runtime.files import path_inside
    from sil.results.outputs import default_out_dir

    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    (tmp_path / "elsewhere").mkdir()
    # a symbolic link where the default would be: never followed, the next name is taken
    (tmp_path / "runs" / "strategy2-event-seed1").symlink_to(tmp_path / "elsewhere")
    assert default_out_dir(load_scenario(PARENT)) == Path("runs") / "strategy2-event-seed1-2"
    with pytest.raises(ConfigError, match="outside runs/"):
        path_inside(Path("runs"), "strategy2-event-seed1", "run directory")
    for name in ("..", "a/b", "x" * 300, "tab\there", ""):
        with pytest.raises(ConfigError, match="run directory"):
            path_inside(Path("runs"), name, "run directory")
    assert list((tmp_path / "elsewhere").iterdir()) == []


def test_sweep_run_ids_are_one_safe_path_component():
    from sil.sweeps.plan import check_run_id, make_plan, point_slug

    for value in ("../../x", "a/b", "..", "a..b", "x" * 200, "\x07"):
        slug = point_slug((("coordination.mode", value),))
        run_id = check_run_id(f"{slug}-seed1")
        assert "/" not in run_id and ".." not in run_id and len(run_id) <= 128
    for bad in ("../x", "a/b-seed1", "..", "x" * 129, "bell\x07-seed1", ".hidden"):
        with pytest.raises(ConfigError, match="run id"):
            check_run_id(bad)
    plan = make_plan(PARENT, "inprocess", [1], grid=[("coordination.mode", ["../../x", "event"])])
    assert all("/" not in r.run_id and ".." not in r.run_id for r in plan.runs)


def test_a_deep_set_value_or_key_is_refused_not_a_recursion_error(tmp_path):
    from runtime.config import load_scenario
    with pytest.raises(ConfigError, match="nest more than 32 levels deep"):
        load_scenario(PARENT, ["run.name=" + "[" * 5000 + "]" * 5000])
    with pytest.raises(ConfigError, match="nest more than 32 levels deep"):
        load_scenario(PARENT, ["." .join(["k"] * 5000) + "=1"])


def test_the_scan_sees_no_brackets_in_strings_or_comments():
    from runtime.files import too_deep
    deep = "[" * 40
    for text in (f'a = "{deep}"', f"a = '{deep}'", f'a = """\n{deep}\n"""', f"a = '''{deep}'''",
                 f"# {deep}", f'a = "\\" {deep}"', f'a = "\\\\"\nb = 1 # {deep}'):
        assert not too_deep(text), text
    assert too_deep("a = " + deep)
    assert too_deep('a = "x"' + " = {b = " * 40)
