//! Counters the base station exposes at `/metrics` in Prometheus text format.

use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};

/// Counters; all monotonic except the gauges noted.
#[derive(Debug, Default)]
pub struct Metrics {
    pub samples_received: AtomicU64,
    pub samples_stored: AtomicU64,
    pub samples_duplicate: AtomicU64,
    pub messages_received: AtomicU64,
    pub bad_payloads: AtomicU64,
    pub bad_wrong_version: AtomicU64,
    pub bad_invalid: AtomicU64,
    pub bad_unknown_robot: AtomicU64,
    pub bad_key: AtomicU64,
    pub alarms_received: AtomicU64,
    /// Alarms stored under a target (received ones not yet filed are in flight).
    pub alarms_filed: AtomicU64,
    pub targets_created: AtomicU64,
    pub reconstructions: AtomicU64,
    pub reconstruction_failures: AtomicU64,
    pub decisions: AtomicU64,
    pub commands_sent: AtomicU64,
    pub acks_received: AtomicU64,
    pub http_requests: AtomicU64,
    /// Gauge: robots currently online.
    pub robots_online: AtomicU64,
    /// Gauge: ingest lag of the last detector batch, in microseconds.
    pub ingest_lag_us: AtomicU64,
}

impl Metrics {
    pub fn inc(c: &AtomicU64) {
        c.fetch_add(1, Ordering::Relaxed);
    }

    /// Prometheus exposition text.
    pub fn render(&self) -> String {
        let mut out = String::new();
        let rows: [(&str, &str, &AtomicU64, &str); 20] = [
            (
                "demine_samples_received_total",
                "Detector samples received over zenoh",
                &self.samples_received,
                "counter",
            ),
            (
                "demine_samples_stored_total",
                "Detector samples committed to the store",
                &self.samples_stored,
                "counter",
            ),
            (
                "demine_samples_duplicate_total",
                "Detector samples received again and skipped",
                &self.samples_duplicate,
                "counter",
            ),
            (
                "demine_messages_received_total",
                "Messages received over zenoh",
                &self.messages_received,
                "counter",
            ),
            (
                "demine_bad_payload_total",
                "Payloads that were not demine CBOR",
                &self.bad_payloads,
                "counter",
            ),
            (
                "demine_bad_version_total",
                "Payloads with an unsupported protocol version",
                &self.bad_wrong_version,
                "counter",
            ),
            (
                "demine_bad_invalid_total",
                "Payloads with invalid values (NaN, sizes)",
                &self.bad_invalid,
                "counter",
            ),
            (
                "demine_bad_unknown_robot_total",
                "Payloads from robot ids not accepted",
                &self.bad_unknown_robot,
                "counter",
            ),
            (
                "demine_bad_key_total",
                "Payloads whose key does not match their content",
                &self.bad_key,
                "counter",
            ),
            (
                "demine_alarms_received_total",
                "Alarms received",
                &self.alarms_received,
                "counter",
            ),
            (
                "demine_alarms_filed_total",
                "Alarms stored under a target",
                &self.alarms_filed,
                "counter",
            ),
            (
                "demine_targets_created_total",
                "Targets created",
                &self.targets_created,
                "counter",
            ),
            (
                "demine_reconstructions_total",
                "Reconstructions completed",
                &self.reconstructions,
                "counter",
            ),
            (
                "demine_reconstruction_failures_total",
                "Reconstructions that failed",
                &self.reconstruction_failures,
                "counter",
            ),
            (
                "demine_decisions_total",
                "Decisions recorded",
                &self.decisions,
                "counter",
            ),
            (
                "demine_commands_sent_total",
                "Commands sent to robots",
                &self.commands_sent,
                "counter",
            ),
            (
                "demine_acks_received_total",
                "Command acknowledgements received",
                &self.acks_received,
                "counter",
            ),
            (
                "demine_http_requests_total",
                "HTTP API requests",
                &self.http_requests,
                "counter",
            ),
            (
                "demine_robots_online",
                "Robots online",
                &self.robots_online,
                "gauge",
            ),
            (
                "demine_ingest_lag_microseconds",
                "Time from sample to commit of the last batch",
                &self.ingest_lag_us,
                "gauge",
            ),
        ];
        for (name, help, v, kind) in rows {
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} {kind}\n{name} {}",
                v.load(Ordering::Relaxed)
            );
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_prometheus_text() {
        let m = Metrics::default();
        Metrics::inc(&m.bad_payloads);
        let text = m.render();
        assert!(
            text.contains("# TYPE demine_bad_payload_total counter\ndemine_bad_payload_total 1\n")
        );
    }
}
