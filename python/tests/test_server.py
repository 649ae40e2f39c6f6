"""`rlflow.fetch_model` against a real `rlflow-server` over TLS.

The certificates come from docs/deploy.md's OpenSSL recipe (run here, so the
recipe is tested too); the server is the real binary with one in-process
worker, and a job is trained through it. The model arrives over `https://`
verified against the test CA; another CA, clear-text `http://` to the TLS
port and `https://` to a clear-text server all fail with what went wrong."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest

import rlflow

TOKEN = "python-tls-test-token-0123456789"


def _openssl(*args: str, cwd: Path) -> None:
    out = subprocess.run(["openssl", *args], cwd=cwd, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, f"openssl {' '.join(args)}: {out.stderr}"


def _make_ca(d: Path, name: str) -> tuple[Path, Path, Path]:
    """docs/deploy.md's recipe: a CA, and a server certificate it signs for
    `localhost`."""
    d.mkdir()
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-days", "30",
             "-subj", f"/CN=rlflow test CA {name}", "-keyout", "ca.key", "-out", "ca.pem", cwd=d)
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
             "-subj", "/CN=localhost", "-keyout", "server.key", "-out", "server.csr", cwd=d)
    (d / "ext").write_text("subjectAltName=DNS:localhost\nbasicConstraints=CA:FALSE\nextendedKeyUsage=serverAuth\n")
    _openssl("x509", "-req", "-in", "server.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
             "-days", "30", "-extfile", "ext", "-out", "server.pem", cwd=d)
    return d / "ca.pem", d / "server.pem", d / "server.key"


def _server_binary(cli_exe: str) -> str:
    exe = Path(cli_exe).with_name("rlflow-server")
    if exe.exists():
        return str(exe)
    found = shutil.which("rlflow-server")
    if found:
        return found
    if os.environ.get("CI"):
        pytest.fail(f"rlflow-server not found next to {cli_exe}")
    pytest.skip("rlflow-server not built (cargo build -p rlflow-server)")


class _Server:
    def __init__(self, exe: str, data: Path, tls: tuple[Path, Path] | None, workers: int) -> None:
        args = [exe, "--listen", "127.0.0.1:0", "--workers", str(workers), "--data-dir", str(data)]
        if tls is not None:
            args += ["--tls-cert", str(tls[0]), "--tls-key", str(tls[1])]
        env = {**os.environ, "RLFLOW_TOKEN": TOKEN, "RUST_LOG": "warn"}
        self.log = data.with_suffix(".log")
        self.proc = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=self.log.open("w"), text=True)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        assert line, f"rlflow-server did not start: {self.log.read_text()}"
        # "listening on URL": the last word; the certificate names localhost.
        self.url = line.split()[-1].replace("127.0.0.1", "localhost")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()


@pytest.fixture(scope="module")
def tls_job(cli, tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path, Path, int]]:
    """A TLS server holding one succeeded QL TGV job: (url, ca, other CA, job id)."""
    if shutil.which("openssl") is None:
        if os.environ.get("CI"):
            pytest.fail("openssl not installed (.ci/run installs it)")
        pytest.skip("openssl not installed")
    d = tmp_path_factory.mktemp("tls")
    ca, cert, key = _make_ca(d / "ca", "one")
    other_ca, _, _ = _make_ca(d / "other", "two")
    server = _Server(_server_binary(cli.exe), d / "data", (cert, key), workers=1)
    try:
        base = [cli.exe, "--server", server.url, "--token", TOKEN, "--ca-file", str(ca)]
        out = subprocess.run(
            [*base, "submit", "ql", "TGV", "--seeds", "1", "--episodes", "200", "--eval-episodes", "50", "--json"],
            capture_output=True, text=True, timeout=120,
        )
        assert out.returncode == 0, out.stderr
        experiment = str(json.loads(out.stdout)["experiment_id"])
        end = time.monotonic() + 300
        while True:
            out = subprocess.run([*base, "status", experiment, "--json"], capture_output=True, text=True, timeout=60)
            assert out.returncode == 0, out.stderr
            job = json.loads(out.stdout)["jobs"][0]
            if job["state"] == "succeeded":
                break
            assert job["state"] in ("queued", "running"), job
            assert time.monotonic() < end, f"the job did not succeed: {job}\n{server.log.read_text()}"
            time.sleep(0.5)
        yield server.url, ca, other_ca, int(job["id"])
    finally:
        server.stop()


@pytest.fixture(autouse=True)
def _no_ambient_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("RLFLOW_SERVER", "RLFLOW_TOKEN", "RLFLOW_CA_FILE"):
        monkeypatch.delenv(name, raising=False)


def test_the_model_arrives_over_https_verified_against_the_ca(tls_job) -> None:
    url, ca, _, job = tls_job
    model = rlflow.fetch_model(job, url, token=TOKEN, ca_file=ca)
    assert (model.algo, model.env, model.seed) == ("ql", "TGV", 0)
    obs = np.random.default_rng(0).normal(size=(10, model.obs_dim)) * 0.3
    directions = model.predict(obs)
    assert directions.shape == (10, 2)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0, atol=1e-12)


def test_the_environment_gives_server_token_and_ca(tls_job, monkeypatch: pytest.MonkeyPatch) -> None:
    url, ca, _, job = tls_job
    monkeypatch.setenv("RLFLOW_SERVER", url)
    monkeypatch.setenv("RLFLOW_TOKEN", TOKEN)
    monkeypatch.setenv("RLFLOW_CA_FILE", str(ca))
    assert rlflow.fetch_model(job).algo == "ql"


def test_a_certificate_of_another_ca_is_refused(tls_job) -> None:
    url, _, other_ca, job = tls_job
    with pytest.raises(ConnectionError, match="certificate is not trusted.*ca_file"):
        rlflow.fetch_model(job, url, token=TOKEN, ca_file=other_ca)
    # Nor do the system's roots vouch for a private CA.
    with pytest.raises(ConnectionError, match="not trusted"):
        rlflow.fetch_model(job, url, token=TOKEN)


def test_clear_text_to_the_tls_port_is_refused_not_downgraded(tls_job) -> None:
    url, _, _, job = tls_job
    with pytest.raises(RuntimeError, match="speaks TLS: use https://"):
        rlflow.fetch_model(job, url.replace("https://", "http://"), token=TOKEN)


def test_https_to_a_clear_text_server_fails(cli, tls_job, tmp_path: Path) -> None:
    _, ca, _, job = tls_job
    plain = _Server(_server_binary(cli.exe), tmp_path / "plain", None, workers=0)
    try:
        assert plain.url.startswith("http://")
        with pytest.raises(ConnectionError, match="TLS handshake failed.*clear text"):
            rlflow.fetch_model(job, plain.url.replace("http://", "https://"), token=TOKEN, ca_file=ca)
    finally:
        plain.stop()


def test_bad_arguments_say_what_is_allowed(tls_job, tmp_path: Path) -> None:
    url, ca, _, job = tls_job
    with pytest.raises(LookupError, match="job 999999 has no model"):
        rlflow.fetch_model(999999, url, token=TOKEN, ca_file=ca)
    with pytest.raises(ValueError, match="positive integer"):
        rlflow.fetch_model(0, url)
    with pytest.raises(ValueError, match="http:// or https://"):
        rlflow.fetch_model(job, "ftp://localhost:1")
    with pytest.raises(ValueError, match="no server"):
        rlflow.fetch_model(job)
    with pytest.raises(ValueError, match="cannot read the CA file.*missing.pem"):
        rlflow.fetch_model(job, url, ca_file=tmp_path / "missing.pem")
