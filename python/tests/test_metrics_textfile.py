"""End to end: `[metrics] textfile` of the real rascened in simulation mode, read by the
reference parser of the Prometheus text format (the `prometheus_client` package), as
node_exporter's textfile collector would read it.

Runs only when RASCENED_BIN names the daemon binary.
"""

import os
import signal
import subprocess
import time
import uuid
from pathlib import Path

import pytest

DAEMON_BIN = os.environ.get("RASCENED_BIN")
pytestmark = pytest.mark.skipif(
    not DAEMON_BIN, reason="RASCENED_BIN is not set (path of a built rascened binary)"
)

APPEAR_TIMEOUT_S = 30.0


def read_metrics(path: Path) -> dict[str, tuple[str, dict[tuple[tuple[str, str], ...], float]]]:
    """Each family's type and its samples by their labels."""
    from prometheus_client.parser import text_string_to_metric_families

    families = {}
    for family in text_string_to_metric_families(path.read_text()):
        samples = {tuple(sorted(s.labels.items())): s.value for s in family.samples}
        families[family.name] = (family.type, samples)
    return families


def test_the_textfile_carries_the_status_figures_and_goes_with_the_daemon(tmp_path: Path) -> None:
    assert DAEMON_BIN is not None
    prefix = f"metrics_{uuid.uuid4().hex[:8]}"
    textfile = tmp_path / "rascened.prom"
    config = tmp_path / "rascened.toml"
    config.write_text(f'[metrics]\ntextfile = "{textfile}"\n')
    with open(tmp_path / "rascened.log", "wb") as log:
        daemon = subprocess.Popen(
            [DAEMON_BIN, "--sim", "--config", str(config), "--service-prefix", prefix],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    try:
        deadline = time.monotonic() + APPEAR_TIMEOUT_S
        families: dict = {}
        # Two seconds of frames: a steady rate, counters past the first tick.
        while time.monotonic() < deadline:
            assert daemon.poll() is None, (tmp_path / "rascened.log").read_text()
            if textfile.exists():
                families = read_metrics(textfile)
                published = families["rascene_frames_published"][1]
                if published[(("prefix", prefix),)] >= 20:
                    break
            time.sleep(0.1)
        else:
            pytest.fail(f"no 20 frames in the textfile within {APPEAR_TIMEOUT_S} s")
        labels = (("prefix", prefix),)
        # The parser strips a counter's _total suffix from the family's name.
        assert families["rascene_frames_published"][0] == "counter"
        rate = families["rascene_frames_per_second"]
        assert rate == ("gauge", {labels: pytest.approx(10.0, abs=1.0)})
        assert families["rascene_rf_on"][1] == {labels: 1.0}
        assert families["rascene_simulated"][1] == {labels: 1.0}
        faults = families["rascene_board_faults"]
        assert faults[0] == "counter"
        assert {dict(k)["kind"] for k in faults[1]} == {"timeout", "dma", "core", "short_transfer"}
        latency = families["rascene_frame_latency_seconds"][1]
        p50 = latency[tuple(sorted(labels + (("statistic", "recent_p50"),)))]
        # Frame start to publish on the simulated board: tens of ms, never seconds.
        assert 0.001 < p50 < 1.0, p50
        assert 40.0 < families["rascene_temperature_celsius"][1][labels] < 60.0
        assert families["rascene_board_clock_settled"][1] == {labels: 1.0}
        assert textfile.stat().st_mode & 0o777 == 0o644
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=30)
    assert daemon.returncode == 0, (tmp_path / "rascened.log").read_text()
    assert not textfile.exists(), "a stopped daemon leaves no figures that look current"
    assert list(tmp_path.glob(".rascened-metrics*")) == []
