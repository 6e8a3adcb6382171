"""The quick test loop: `pytest -m "not cluster"` leaves out every test that starts service processes,
TLS sessions, network namespaces or Prometheus, and nothing else; the full run keeps them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).parent.parent
CLUSTER_MODULES = ("test_services.py", "test_hosts.py", "test_prometheus.py")  # every test in them starts processes
TLS_FIXTURE = "tls_dir"  # test_deploy.py's throwaway certificates: the tests that open TLS sessions


def collected(*args: str) -> list[str]:
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider", *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    return [line for line in out.stdout.splitlines() if "::" in line]


def test_the_quick_loop_leaves_out_exactly_the_cluster_tests():
    everything, quick = collected(), collected("-m", "not cluster")
    left_out = set(everything) - set(quick)
    assert set(quick) <= set(everything) and left_out
    for test in everything:
        module = test.split("::")[0].rsplit("/", 1)[-1]
        source = (REPO / test.split("::")[0]).read_text()
        name = test.split("::")[1].split("[")[0]
        uses_tls = f"def {name}({TLS_FIXTURE}" in source
        assert (test in left_out) == (module in CLUSTER_MODULES or uses_tls), test


def test_the_marker_is_registered():
    out = subprocess.run([sys.executable, "-m", "pytest", "--markers"], capture_output=True, text=True, cwd=REPO)
    assert "@pytest.mark.cluster:" in out.stdout
