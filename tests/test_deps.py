"""`make deps`: what it installs, with what, and the one line it stops with otherwise.

apt-get, apt-cache, sudo and id are replaced by stubs on PATH that log their arguments, so
the test runs as any user and installs nothing.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def stub(bindir: Path, name: str, body: str) -> None:
    path = bindir / name
    path.write_text(f"#!/bin/sh\n{body}\n")
    path.chmod(0o755)


@pytest.fixture
def bindir(tmp_path: Path) -> Path:
    d = tmp_path / "bin"
    d.mkdir()
    log = tmp_path / "log"
    for tool in ("apt-get", "apt-cache"):
        stub(d, tool, f'echo "{tool} $*" >> {log}')
    return d


def deps(bindir: Path, checks: str, uid: int) -> subprocess.CompletedProcess:
    stub(bindir, "id", f"echo {uid}")
    env = {**os.environ, "PATH": f"{bindir}:{os.environ['PATH']}"}
    return subprocess.run(["make", "--no-print-directory", "deps", f"DEPS_CHECKS={checks}"],
                          cwd=ROOT, capture_output=True, text=True, env=env)


def log_of(bindir: Path) -> list[str]:
    log = bindir.parent / "log"
    return log.read_text().splitlines() if log.exists() else []


def test_nothing_missing_means_nothing_run_and_nothing_said(bindir: Path) -> None:
    result = deps(bindir, "sh:dash /bin/s?:coreutils", uid=1000)
    assert (result.returncode, result.stdout, result.stderr) == (0, "", "")
    assert log_of(bindir) == []


def test_root_installs_each_missing_package_once_with_apt_get(bindir: Path) -> None:
    result = deps(bindir, "no-such-tool-1:pkg-a /no/such/*.a:pkg-b no-such-tool-2:pkg-a sh:dash",
                  uid=0)
    assert result.returncode == 0, result.stderr
    assert log_of(bindir) == [
        "apt-cache show pkg-a pkg-b",
        "apt-get install -y -q --no-install-recommends pkg-a pkg-b"]
    assert "installed pkg-a pkg-b" in result.stdout


def test_a_user_with_passwordless_sudo_installs_through_sudo_n(bindir: Path) -> None:
    stub(bindir, "sudo", f'echo "sudo $*" >> {bindir.parent / "log"}; '
                         '[ "$1" = -n ] && shift && [ "$1" = true ] || exec "$@"')
    result = deps(bindir, "no-such-tool:pkg-a", uid=1000)
    assert result.returncode == 0, result.stderr
    assert log_of(bindir) == [
        "sudo -n true",
        "apt-cache show pkg-a",
        "sudo -n apt-get install -y -q --no-install-recommends pkg-a",
        "apt-get install -y -q --no-install-recommends pkg-a"]


def test_without_root_or_sudo_it_stops_with_one_line_naming_packages_and_command(
        bindir: Path) -> None:
    stub(bindir, "sudo", "exit 1")
    result = deps(bindir, "no-such-tool:pkg-a /no/such/file:pkg-b", uid=1000)
    assert result.returncode != 0
    lines = [ln for ln in result.stderr.splitlines() if not ln.startswith("make:")]
    assert lines == ["make deps: missing Debian packages: pkg-a pkg-b; install them with: "
                     "sudo apt-get update && sudo apt-get install -y --no-install-recommends "
                     "pkg-a pkg-b"]
    assert log_of(bindir) == []


def test_a_failed_install_says_so_and_fails(bindir: Path) -> None:
    stub(bindir, "apt-get", 'echo "E: Unable to locate package $6" >&2; exit 100')
    result = deps(bindir, "no-such-tool:pkg-a", uid=0)
    assert result.returncode != 0
    assert "E: Unable to locate package" in result.stderr
    assert "make deps: 'apt-get install pkg-a' failed" in result.stderr


def test_a_fresh_machine_without_package_lists_runs_update_first(bindir: Path) -> None:
    log = bindir.parent / "log"
    stub(bindir, "apt-cache", f'echo "apt-cache $*" >> {log}; exit 100')
    result = deps(bindir, "no-such-tool:pkg-a", uid=0)
    assert result.returncode == 0, result.stderr
    assert log_of(bindir) == [
        "apt-cache show pkg-a",
        "apt-get update -q",
        "apt-get install -y -q --no-install-recommends pkg-a"]
