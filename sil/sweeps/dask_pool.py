"""Running a sweep's runs on an existing Dask cluster (``cpf sweep --scheduler ADDRESS``).

Each run is one task. The client ships what the run needs as bytes (no shared file
system is assumed): the run's scenario resolved on the client (every override, the
seed and the duration applied, every default filled in) with its vehicle files beside
it. The task writes them to a temporary directory on the worker, runs ``cpf run`` on
them in a subprocess exactly as the local pool does, and returns the run directory as
a tar.gz (gzip level 1: a 6 MB run in 0.2 s rather than 0.8 s at the default level); the
client unpacks it under OUT/runs/<run-id>. A resolved scenario gives the numbers of the
scenario it was resolved from (scenario.resolved.toml repeats a run, tests/test_cli.py);
the client puts its own resolved file back in place of the worker's, whose vehicle paths
were the worker's temporary ones.

Workers need this package installed (``pip install '.[dask]'``) and import it from
their cwd or site-packages. A Ctrl-C sets a Dask Event that every task polls: it stops
its subprocess (SIGTERM, SIGKILL after a grace) and returns; the client cancels the rest.
"""
from __future__ import annotations

import io
import subprocess
import tarfile
import tempfile
import time
import uuid
from pathlib import Path
from typing import Callable

import tomli_w

from runtime.errors import ConfigError
from runtime.files import TOML_MAX_BYTES, read_file
from sil.sweeps.plan import RunSpec, write_record
from sil.sweeps.local_pool import GRACE_S, Outcome, cpf_command, signals_held, stop_process

POLL_S = 1.0            # how often a task looks at the stop event
MAX_LOG_CHARS = 20_000  # the tail of a run's output shipped back


def bundle(spec: RunSpec) -> tuple[dict[str, bytes], dict]:
    """{relative path: bytes} a worker needs for ``spec``, and the client's resolved dict."""
    from runtime.config import load_scenario

    loaded = load_scenario(spec.scenario, spec.scenario_overrides())
    resolved = loaded.resolved_dict()
    shipped = {k: v for k, v in resolved.get("zenoh", {}).items() if k == "credentials_dir" and v}
    shipped.update({k: v for k, v in resolved.get("mavlink", {}).get("signing", {}).items()
                    if k.endswith("_key_file") and v})
    if shipped:
        raise ConfigError(f"{', '.join(sorted(shipped))}: a Dask sweep does not ship key or "
                          "credential files to workers; use throwaway ones (generate) or run locally")
    files: dict[str, bytes] = {}
    worker = {**resolved, "vehicles": []}
    names: dict[str, str] = {}
    for v in resolved["vehicles"]:
        path = v["model"]
        if path not in names:
            names[path] = f"models/{len(names)}-{Path(path).name}"
            files[names[path]] = read_file(path, "vehicle file", TOML_MAX_BYTES)
        worker["vehicles"].append({**v, "model": names[path]})
    files["scenario.toml"] = tomli_w.dumps(worker).encode()
    return files, resolved


def remote_run(files: dict[str, bytes], mode: str, plots: bool, stop_event: str | None,
               timeout_s: float | None) -> dict:
    """The task: one ``cpf run`` on the worker; returns its exit code, output and run dir."""
    with tempfile.TemporaryDirectory(prefix="cpf-sweep-") as tmp:
        tmp = Path(tmp)
        for rel, content in files.items():
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            (tmp / rel).write_bytes(content)
        run_dir = tmp / "run"
        args = ["run", str(tmp / "scenario.toml"), "--mode", mode, "--out", str(run_dir),
                "--quiet"] + ([] if plots else ["--no-plots"])
        if mode != "inprocess":
            args += ["--port-base", "auto"]
        event = _event(stop_event)
        start, error = time.monotonic(), None
        with (tmp / "output.log").open("wb") as log:
            proc = subprocess.Popen(cpf_command(args), stdout=log, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
            try:
                while True:
                    try:
                        proc.wait(timeout=POLL_S)
                        break
                    except subprocess.TimeoutExpired:
                        pass
                    if event is not None and event.is_set():
                        error = "interrupted (sweep stopped)"
                    elif timeout_s is not None and time.monotonic() - start > timeout_s:
                        error = f"timed out after {timeout_s:g} s"
                    if error:
                        stop_process(proc, GRACE_S)
                        break
            finally:
                if proc.poll() is None:
                    stop_process(proc, GRACE_S)
        archive = io.BytesIO()
        if run_dir.is_dir():
            with tarfile.open(fileobj=archive, mode="w:gz", compresslevel=1) as tar:
                tar.add(run_dir, arcname=".")
        text = (tmp / "output.log").read_text(errors="replace")[-MAX_LOG_CHARS:]
        return {"exit_code": proc.returncode, "error": error, "output": text,
                "archive": archive.getvalue() if run_dir.is_dir() else None}


def _event(name: str | None):
    if name is None:
        return None
    try:
        from distributed import Event
        return Event(name)
    except (ImportError, ValueError):    # not inside a worker: no stop event
        return None


SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")


def check_address(address: str) -> None:
    """ConfigError unless ``address`` reads as a scheduler address (tcp://host:port)."""
    try:
        from distributed.comm import parse_address, parse_host_port
    except ImportError:
        raise ConfigError("--scheduler needs dask.distributed: pip install 'cpf-sil[dask]'") from None
    try:
        scheme, location = parse_address(address)
        parse_host_port(location)
    except ValueError as exc:
        raise ConfigError(f"--scheduler {address!r}: {exc}; expected e.g. tcp://host:8786") from None
    if scheme not in SCHEMES:
        raise ConfigError(f"--scheduler {address!r}: scheme {scheme!r}; expected one of "
                          f"{', '.join(SCHEMES)} (e.g. tcp://host:8786)")


def connect(address: str, timeout_s: float):
    """A Client of the cluster at ``address``, or RuntimeError (exit 1) saying why not."""
    from distributed import Client
    try:
        return Client(address, timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise RuntimeError(f"--scheduler {address}: cannot reach a Dask scheduler there within "
                           f"{timeout_s:g} s ({type(exc).__name__}: {exc})") from None


def unpack(run_dir: Path, archive: bytes, resolved: dict) -> None:
    """Write a worker's run directory at ``run_dir`` (replacing only a run's own one)."""
    from sil.results.outputs import prepare_out_dir
    prepare_out_dir(run_dir, overwrite=True)
    with tarfile.open(fileobj=io.BytesIO(archive), mode="r:gz") as tar:
        tar.extractall(run_dir, filter="data")
    with (run_dir / "scenario.resolved.toml").open("wb") as f:
        tomli_w.dump(resolved, f)


class DaskPool:
    """The same interface as sil.sweeps.local_pool.LocalPool, on a Dask cluster: ``prepare``
    (ConfigError before anything is sent), ``connect`` (RuntimeError), ``run``, ``close``."""

    def __init__(self, out: Path, address: str, plots: bool, run_timeout_s: float | None,
                 connect_timeout_s: float = 10.0):
        check_address(address)
        self.out, self.address, self.plots = out, address, plots
        self.timeout, self.connect_timeout = run_timeout_s, connect_timeout_s
        self.client, self._bundles = None, {}

    def prepare(self, todo: list[RunSpec]) -> None:
        self._bundles = {spec.run_id: bundle(spec) for spec in todo}

    def connect(self) -> None:
        self.client = connect(self.address, self.connect_timeout)

    def close(self) -> None:
        if self.client is not None:
            self.client.close(timeout=GRACE_S)
            self.client = None

    def run(self, todo: list[RunSpec], on_done: Callable[[RunSpec, Outcome], None]) -> None:
        from distributed import Event, as_completed

        (self.out / "logs").mkdir(parents=True, exist_ok=True)
        client = self.client
        stop_name = f"cpf-sweep-stop-{uuid.uuid4().hex}"
        stop = Event(stop_name, client=client)
        futures, resolved = {}, {}
        try:
            for spec in todo:
                files, resolved[spec.run_id] = self._bundles.pop(spec.run_id)
                fut = client.submit(remote_run, files, spec.mode, self.plots, stop_name,
                                    self.timeout, key=f"cpf-run-{spec.run_id}-{uuid.uuid4().hex[:8]}",
                                    pure=False)
                futures[fut] = spec
            for fut in as_completed(list(futures), loop=client.loop):
                spec = futures.pop(fut)
                on_done(spec, self._land(spec, fut, resolved[spec.run_id]))
        except BaseException:
            with signals_held():
                stop.set()                # running tasks stop their cpf run and return
                client.cancel(list(futures))
                self.close()
            raise

    def _land(self, spec: RunSpec, fut, resolved: dict) -> Outcome:
        run_dir = self.out / "runs" / spec.run_id
        try:
            result = fut.result()
        except Exception as exc:          # the task failed (a worker lost, an import error)
            return Outcome(spec.run_id, None, f"task failed: {type(exc).__name__}: {exc}")
        (self.out / "logs" / f"{spec.run_id}.log").write_text(result["output"])
        if result["archive"] is not None:
            try:
                unpack(run_dir, result["archive"], resolved)
            except Exception as exc:      # a directory that is not a run's, a bad archive
                return Outcome(spec.run_id, result["exit_code"], f"cannot write {run_dir}: {exc}")
        write_record(run_dir, spec, result["exit_code"], f"dask {self.address}")
        return Outcome(spec.run_id, result["exit_code"], result["error"])
