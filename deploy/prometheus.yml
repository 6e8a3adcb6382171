# Prometheus scrape config for a ctxnav cluster (metric names: shared/metrics.py).
#
#     prometheus --config.file=deploy/prometheus.yml
#
# As written it scrapes a local cluster, everything on this host and on 127.0.0.1 (the services'
# default metrics address):
#   learner    127.0.0.1:9100   (ctxnav learner --metrics-port, default 9100)
#   evaluator  127.0.0.1:9102   (ctxnav evaluator --metrics-port, default 9102)
#   actors     127.0.0.1:9110-9117, actor i on 9110+i (the local cluster launcher and
#              deploy/remote-actors.sh start actors with --metrics-port 9110+i)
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
