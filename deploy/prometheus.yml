# Prometheus scrape config for a ctxnav cluster (metric names: shared/metrics.py).
#
#     prometheus --config.file=deploy/prometheus.yml
#
# As written it scrapes a local cluster, everything on this host and on 127.0.0.1 (the services'
# default metrics address):
#   learner    127.0.0.1:9100   (ctxnav learner --metrics-port, default 9100)
#   launcher   127.0.0.1:9101   (`ctxnav cluster`'s own: the restarts of its children, 1 above the learner's)
#   evaluator  127.0.0.1:9102   (ctxnav evaluator --metrics-port, default 9102)
#   actors     127.0.0.1:9110-9117, actor i on 9110+i (the local cluster launcher and
#              deploy/remote-actors.sh start actors with --metrics-port 9110+i), plus every actor
#              listed in ../runs/local/prometheus-actors.json: `ctxnav cluster` writes that file
#              (file-based service discovery, re-read when it changes) with exactly the actors it
#              started, one per CPU beyond the first, so also those past 9117. Paths here are
#              relative to this file's folder: ../runs/local is the cluster's default --run-dir
#              when started from the repository root (deploy/run-local.sh does); for another
#              --run-dir, point the path at <run-dir>/prometheus-actors.json. An actor listed both
#              statically and in the file has the same labels, so it is scraped once.
# A target whose service is not running just shows as down (up == 0); that is harmless.
#
# Remote hosts: the services bind /metrics to 127.0.0.1 unless told otherwise, so first start
# them with an address Prometheus can reach, e.g. on actor host B
#     METRICS_ADDRESS=0.0.0.0 deploy/remote-actors.sh tcp/hostA:7447 8
# (and `ctxnav learner --metrics-address 0.0.0.0`), let only the Prometheus host through the
# firewall to those ports, then add one targets list per host below, e.g.
#       - targets: [hostB:9110, hostB:9111, hostB:9112, hostB:9113,
#                   hostB:9114, hostB:9115, hostB:9116, hostB:9117]
#         labels:
#           host: hostB
# under the ctxnav-actor job (and change 127.0.0.1 to hostA in the learner and evaluator jobs if
# Prometheus runs elsewhere). Then reload: `kill -HUP <prometheus pid>` or restart it.

global:
  scrape_interval: 5s  # frames/s and losses move fast; 5 s keeps rate() windows of 1m meaningful
  scrape_timeout: 4s  # must not exceed scrape_interval
  evaluation_interval: 15s  # no recording or alerting rules here

scrape_configs:
  - job_name: ctxnav-learner
    static_configs:
      - targets: ["127.0.0.1:9100"]
        labels:
          host: local

  - job_name: ctxnav-launcher
    static_configs:
      - targets: ["127.0.0.1:9101"]
        labels:
          host: local

  - job_name: ctxnav-evaluator
    static_configs:
      - targets: ["127.0.0.1:9102"]
        labels:
          host: local

  - job_name: ctxnav-actor
    static_configs:
      - targets:
          - "127.0.0.1:9110"
          - "127.0.0.1:9111"
          - "127.0.0.1:9112"
          - "127.0.0.1:9113"
          - "127.0.0.1:9114"
          - "127.0.0.1:9115"
          - "127.0.0.1:9116"
          - "127.0.0.1:9117"
        labels:
          host: local
    file_sd_configs:
      - files: [../runs/local/prometheus-actors.json]  # written by `ctxnav cluster`, labels host: local
        refresh_interval: 10s  # also finds the file when runs/local did not exist yet at start
