"""Trained agents saved by `rlflow-cli train --out` or downloaded from a server."""

from __future__ import annotations

import json
import os
import ssl
import urllib.error
import urllib.parse
import urllib.request
from typing import Any

from ._rlflow import Model

__all__ = ["Model", "fetch_model", "load_model"]

#: The environment variables `fetch_model` reads when an argument is not
#: given: the same names as `rlflow-cli` and `rlflow-worker`.
SERVER_ENV = "RLFLOW_SERVER"
TOKEN_ENV = "RLFLOW_TOKEN"
CA_FILE_ENV = "RLFLOW_CA_FILE"


def load_model(path: str | os.PathLike[str]) -> Model:
    """Read and check a saved model (the versioned JSON format of
    `rlflow-cli train --out`). `model.predict(obs)` gives its deterministic
    direction for one observation or a batch; `model(obs)` is the same."""
    return Model.load(os.fspath(path))


def model_env_config(model: Model) -> dict[str, Any]:
    """The configuration of the environment `model` was trained in."""
    return json.loads(model.env_config_json())


def fetch_model(
    job: int,
    server: str | None = None,
    *,
    token: str | None = None,
    ca_file: str | os.PathLike[str] | None = None,
    timeout: float = 60.0,
) -> Model:
    """Download the best agent of a succeeded job from an rlflow server
    (`GET /api/v1/jobs/{job}/model`, the file `rlflow-cli export` bundles).

    `server` is its URL (`http://` or `https://`), else `$RLFLOW_SERVER`;
    `token` the server's bearer token, else `$RLFLOW_TOKEN` (a server that
    listens beyond loopback answers reads only with it). Over `https://` the
    server's certificate is verified against the system's roots, or against
    `ca_file` (else `$RLFLOW_CA_FILE`) when given, as the CLI's `--ca-file`.
    Nothing falls back to clear text: `https://` to a clear-text server and
    `http://` to a TLS port both fail with what went wrong. Job ids are in
    `rlflow-cli status EXPERIMENT --json` (`jobs[].id`)."""
    if isinstance(job, bool) or not isinstance(job, int) or job < 1:
        raise ValueError(f"job must be a job id, a positive integer; got {job!r}")
    server = server if server is not None else os.environ.get(SERVER_ENV)
    if not server:
        raise ValueError(f"no server: pass server='https://HOST:PORT' or set {SERVER_ENV}")
    parts = urllib.parse.urlsplit(server)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        raise ValueError(f"server must be an http:// or https:// URL with a host; got {server!r}")
    token = token if token is not None else os.environ.get(TOKEN_ENV)
    cafile = os.fspath(ca_file) if ca_file is not None else os.environ.get(CA_FILE_ENV) or None
    context = None
    if parts.scheme == "https":
        try:
            context = ssl.create_default_context(cafile=cafile)
        except (OSError, ssl.SSLError) as e:
            raise ValueError(f"cannot read the CA file {cafile!r}: {e}") from None
    elif ca_file is not None:
        raise ValueError(f"ca_file is for https:// servers; {server!r} is clear text")
    url = f"{server.rstrip('/')}/api/v1/jobs/{job}/model"
    request = urllib.request.Request(url)
    if token:
        request.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(request, timeout=timeout, context=context) as answer:
            data = answer.read()
    except urllib.error.HTTPError as e:
        raise _http_error(e, job, url) from None
    except urllib.error.URLError as e:
        raise ConnectionError(_unreachable(server, e.reason)) from None
    except ssl.SSLError as e:
        raise ConnectionError(_unreachable(server, e)) from None
    return Model.from_bytes(data)


def _http_error(e: urllib.error.HTTPError, job: int, url: str) -> Exception:
    """The server's own words for a refused request (its JSON `error`)."""
    body = e.read().decode("utf-8", "replace")
    try:
        said = json.loads(body)["error"]
    except (ValueError, KeyError, TypeError):
        said = body.strip() or e.reason
    what = f"GET {url}: {e.code}: {said}"
    if e.code == 401:
        return PermissionError(f"{what} (pass token= or set {TOKEN_ENV})")
    if e.code == 404:
        return LookupError(f"{what} (job {job} has no model: it does not exist or has not succeeded)")
    return RuntimeError(what)


def _unreachable(server: str, reason: object) -> str:
    if isinstance(reason, ssl.SSLCertVerificationError):
        return (
            f"cannot reach {server}: its certificate is not trusted ({reason.verify_message}); "
            f"pass ca_file= (or set {CA_FILE_ENV}) to the CA that signed it"
        )
    if isinstance(reason, ssl.SSLError):
        return (
            f"cannot reach {server}: the TLS handshake failed ({reason}); "
            "a server that answers in clear text, not TLS, needs http:// (and sends the token unencrypted)"
        )
    return f"cannot reach {server}: {reason}"
