# An example Prometheus config for handeye cells (docs/operations.md, "Monitoring and
# alerts"): copy its scrape job into your prometheus.yml and list your cells.
#
# The job may have any name. What the alerts need of it: every handeye target carries the
# target label app="handeye" (HandeyeScrapeDown finds the cells Prometheus cannot scrape by
# it: they have no handeye_* series then). Do not add a target label cell_id: every sample
# already carries the config's cell.id as cell_id, and a target label of the same name
# would rename it to exported_cell_id.
global:
  scrape_interval: 30s
  evaluation_interval: 30s

rule_files:
  - handeye-alerts.yml

scrape_configs:
  - job_name: robot-cells
    metrics_path: /metrics
    # where the cells have api.read_requires_token, the scrape sends the token:
    # authorization:
    #   credentials_file: /etc/prometheus/handeye-token
    static_configs:
      - targets: ["cell-9.line-2.example:8000", "cell-10.line-2.example:8000"]
        labels:
          app: handeye
