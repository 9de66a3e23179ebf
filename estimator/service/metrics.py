"""Optional Prometheus endpoint (extra `metrics` = prometheus-client), bound to localhost, off by default.

The exporter reads a snapshot the daemon publishes (`Metrics.publish(snapshot)`), so the processing
loop never blocks on a scrape and no metric object is touched from two threads. Exposed:

    cte_frames_received_total, cte_frames_sent_total, cte_frames_rejected_total,
    cte_errors_total{kind=...}            (rx check kinds, tx errors, bus errors, late frames, ...)
    cte_observer_steps_total, cte_observer_step_seconds_total (sum of core.advance wall time)
    cte_state{state=...} (1 for the current state), cte_input_timeout_mask, cte_kernel_rx_dropped
    cte_frames_read_total                 (frames read from the bus: received + shed + error frames)
    cte_rx_dropped_total{kind=overflow|shed|shed_other}   (lost at the socket / dropped by load shedding)
    cte_rx_lag_seconds                    (largest queue delay of a frame in the last status period)
"""
from __future__ import annotations

import logging

log = logging.getLogger("estimator.metrics")

STATES = ("init", "ok", "degraded", "fault", "silent")


class MetricsUnavailable(RuntimeError):
    pass


class Metrics:
    def __init__(self, address: str = "127.0.0.1", port: int = 9108):
        try:
            from prometheus_client import CollectorRegistry, start_http_server
            from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily
        except ImportError:
            raise MetricsUnavailable(
                "metrics.enabled = true needs prometheus-client: pip install "
                "'clutch-torque-estimator[metrics]'") from None
        self._snap: dict = {}
        self._C, self._G = CounterMetricFamily, GaugeMetricFamily
        self.registry = CollectorRegistry(auto_describe=True)
        self.registry.register(self)
        try:
            self._server, self._thread = start_http_server(port, addr=address, registry=self.registry)
        except OSError as e:
            raise MetricsUnavailable(f"metrics endpoint {address}:{port}: {e.strerror or e}") from None
        self.address, self.port = address, self._server.server_port
        log.info("metrics on http://%s:%d/metrics", self.address, self.port)

    def publish(self, snapshot: dict) -> None:
        self._snap = snapshot                      # atomic rebinding; the collector reads a whole dict

    def describe(self):
        return []

    def collect(self):
        s = self._snap
        C, G = self._C, self._G
        yield C("cte_frames_received", "CAN frames received", value=s.get("frames_rx", 0))
        yield C("cte_frames_sent", "CAN frames sent", value=s.get("frames_sent", 0))
        yield C("cte_frames_rejected", "input frames rejected by rx checks",
                value=s.get("frames_rejected", 0))
        e = C("cte_errors", "errors by kind", labels=["kind"])
        for kind, n in sorted(s.get("errors", {}).items()):
            e.add_metric([kind], n)
        yield e
        yield C("cte_observer_steps", "observer steps run", value=s.get("steps", 0))
        yield C("cte_observer_step_seconds", "wall time spent in observer steps",
                value=s.get("step_seconds", 0.0))
        st = G("cte_state", "estimator state (1 = current)", labels=["state"])
        for name in STATES:
            st.add_metric([name], 1.0 if s.get("state") == name else 0.0)
        yield st
        yield G("cte_input_timeout_mask", "InputTimeoutMask", value=s.get("timeout_mask", 0))
        yield C("cte_frames_read", "CAN frames read from the bus", value=s.get("frames_read", 0))
        d = C("cte_rx_dropped", "frames lost in the receive path by kind", labels=["kind"])
        for kind, n in sorted(s.get("rx_dropped", {}).items()):
            d.add_metric([kind], n)
        yield d
        yield G("cte_rx_lag_seconds", "largest queue delay of a frame in the last status period",
                value=s.get("lag_max", 0.0))
        yield G("cte_kernel_rx_dropped", "interface rx_dropped (sysfs), -1 unknown",
                value=s.get("kernel_rx_dropped", -1))

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
