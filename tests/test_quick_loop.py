"""The quick test loop: the `cluster` marker is on exactly the tests that start service processes, TLS
sessions, network namespaces or Prometheus, so that `pytest -m "not cluster"` leaves out those and
nothing else (the full run, the README's test command, keeps them)."""

from __future__ import annotations

from pathlib import Path

# every test in these starts processes
CLUSTER_MODULES = ("test_services.py", "test_hosts.py", "test_prometheus.py", "test_healing.py")
CLUSTER_FIXTURES = ("tls_dir", "cluster", "hosts", "slurm")  # what a test elsewhere would need to do the same
CLUSTER_TESTS = ("test_a_tiny_plan_runs_is_killed_mid_cell_and_resumes_to_the_same_report",)  # `ctxnav reproduce`


def starts_a_cluster(item) -> bool:
    return (
        Path(item.fspath).name in CLUSTER_MODULES
        or bool(set(CLUSTER_FIXTURES) & set(item.fixturenames))
        or item.name in CLUSTER_TESTS
    )


def test_the_cluster_marker_is_on_exactly_the_cluster_tests(request):
    items = request.session.items  # this run's tests: all of them, or the quick loop's
    for item in items:
        assert (item.get_closest_marker("cluster") is not None) == starts_a_cluster(item), item.nodeid
    if request.config.getoption("markexpr") == "not cluster":
        assert not any(starts_a_cluster(item) for item in items)


def test_the_marker_is_registered_and_unknown_markers_are_errors(request):
    assert any(line.startswith("cluster:") for line in request.config.getini("markers"))
    assert "--strict-markers" in request.config.getini("addopts")
