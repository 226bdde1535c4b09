"""The package itself: its version is the workspace's, and importing it keeps iceoryx2's
warnings off the user's terminal."""

import os
import re
import subprocess
import sys
from pathlib import Path

import rascene

REPOSITORY = Path(__file__).resolve().parents[2]


def test_the_version_is_the_workspace_s() -> None:
    cargo = (REPOSITORY / "Cargo.toml").read_text()
    workspace = cargo[cargo.index("[workspace.package]") :]
    match = re.search(r'^version = "([^"]+)"', workspace, re.MULTILINE)
    assert match, "no version in [workspace.package]"
    assert rascene.__version__ == match.group(1)


def run_python(code: str, **env: str) -> subprocess.CompletedProcess[str]:
    environment = {k: v for k, v in os.environ.items() if k != "IOX2_LOG_LEVEL"} | env
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=60,
        env=environment,
        check=False,
    )


# Opening a service makes an iceoryx2 node, which warns when it finds no config file.
OPEN_ABSENT_SERVICE = """
import rascene
try:
    rascene.RadioFrameSubscriber("rascene-test-no-such-prefix")
except rascene.ServiceUnavailableError as error:
    print("unavailable:", error.reason)
"""


def test_importing_the_package_silences_iceoryx2_s_warnings_unless_asked() -> None:
    quiet = run_python(OPEN_ABSENT_SERVICE)
    assert quiet.returncode == 0, quiet.stderr
    assert "unavailable:" in quiet.stdout, quiet.stdout
    assert "No config file" not in quiet.stderr and quiet.stderr == "", quiet.stderr
    # IOX2_LOG_LEVEL still wins: a user who asks for warnings gets them (this one only where
    # no iceoryx2 config file exists to be loaded).
    configs = [Path("/etc/iceoryx2/iceoryx2.toml"), Path.home() / ".config/iceoryx2/iceoryx2.toml"]
    if not any(path.exists() for path in configs + [Path("config/iceoryx2.toml")]):
        loud = run_python(OPEN_ABSENT_SERVICE, IOX2_LOG_LEVEL="Warn")
        assert loud.returncode == 0, loud.stderr
        assert "No config file" in loud.stderr, loud.stderr
