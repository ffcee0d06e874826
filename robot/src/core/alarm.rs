//! Alarm detection on the detector stream: per-coil, per-channel baselines that
//! track drift and freeze while metal is near, a statistic on channel 3 (the one
//! that is monotonic with distance), hysteresis so one pass over an object gives
//! one detection, and a book that merges repeated detections of one object.
//!
//! The baseline is an exponential average per channel (time constant
//! `baseline_tau_s`), frozen while the statistic is high and for
//! `freeze_hold_s` after, at most `max_freeze_s` in a row. The statistic is `|counts[2] - baseline| / sigma` (threshold in noise sigmas)
//! or `|counts[2] - baseline|` (threshold in counts), with `sigma` the tracked
//! noise of that coil. A detection's position is the centroid of the coil
//! positions above the release level, weighted by `(stat - release)^2`, which
//! sits at the peak for a clean response.

use serde::{Deserialize, Serialize};

use super::sensors::DetectorReading;

/// Units of the alarm thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ThresholdUnit {
    /// Multiples of the tracked noise sigma.
    Sigma,
    /// Counts above the baseline (the default: the VMP3's channel-3 noise is
    /// about 25 counts, and the soil's response swings with the head's height).
    #[default]
    Counts,
}

/// Detector parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AlarmConfig {
    /// Channel of the statistic (2 = the VMP3's channel 3).
    pub channel: usize,
    pub unit: ThresholdUnit,
    /// Statistic that starts a detection.
    pub threshold: f64,
    /// Statistic below which it ends (hysteresis).
    pub release: f64,
    /// Baseline time constant (s): drift slower than this is removed.
    pub baseline_tau_s: f64,
    /// Noise variance time constant (s).
    pub noise_tau_s: f64,
    /// Floor of the noise sigma (counts).
    pub min_sigma_counts: f64,
    /// Baselines freeze while the statistic exceeds this share of `release`.
    pub freeze_fraction: f64,
    /// And stay frozen this long after (s).
    pub freeze_hold_s: f64,
    /// Longest continuous freeze (s): beyond it the baseline tracks again.
    pub max_freeze_s: f64,
    /// Samples per coil before detections may start.
    pub warmup_samples: u32,
    /// A detection longer than this is closed anyway (s).
    pub max_event_s: f64,
    /// Detections within this distance of a known alarm are the same object (m).
    pub merge_radius_m: f64,
}

impl Default for AlarmConfig {
    fn default() -> Self {
        Self {
            channel: 2,
            unit: ThresholdUnit::Counts,
            threshold: 450.0,
            release: 200.0,
            baseline_tau_s: 4.0,
            noise_tau_s: 8.0,
            min_sigma_counts: 2.0,
            freeze_fraction: 0.75,
            freeze_hold_s: 1.5,
            max_freeze_s: 10.0,
            warmup_samples: 20,
            max_event_s: 2.0,
            merge_radius_m: 0.4,
        }
    }
}

/// One pass over an object, seen by one coil.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    pub x_m: f64,
    pub y_m: f64,
    /// Peak statistic.
    pub strength: f64,
    /// Time of the peak (s).
    pub t_s: f64,
    pub coil: u8,
}

#[derive(Debug, Clone, Copy, Default)]
struct Event {
    start_s: f64,
    peak: f64,
    peak_t_s: f64,
    wx: f64,
    wy: f64,
    w: f64,
}

#[derive(Debug, Clone, Copy, Default)]
struct CoilTrack {
    baseline: [f64; 3],
    variance: [f64; 3],
    samples: u32,
    last_t_s: f64,
    frozen_until_s: f64,
    freeze_start_s: f64,
    event: Option<Event>,
}

/// Per-coil baselines and hysteresis.
#[derive(Debug, Clone)]
pub struct AlarmDetector {
    cfg: AlarmConfig,
    coils: [CoilTrack; 3],
    /// A freeze never gives way to tracking (`max_freeze_s` set aside).
    hold_freeze: bool,
}

/// What one reading produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorUpdate {
    /// Statistic of this reading (0 during warm-up).
    pub statistic: f64,
    /// Residual of the statistic's channel above its baseline (counts).
    pub residual_counts: f64,
    /// A detection that just closed.
    pub detection: Option<Detection>,
}

impl AlarmDetector {
    pub fn new(cfg: AlarmConfig) -> Self {
        Self {
            cfg,
            coils: [CoilTrack::default(); 3],
            hold_freeze: false,
        }
    }

    /// While `hold` is set, a baseline frozen near metal stays frozen however long
    /// the metal stays near. For a coil beside an object already alarmed on: a
    /// detour round it, or a scan over it, keeps the head near it for longer than
    /// `max_freeze_s`, and that response is the object, not drift. Tracking it would
    /// lift the baseline toward it, and bare ground further on would read below it
    /// by more than the threshold: false alarms a metre or two away.
    pub fn hold_freeze(&mut self, hold: bool) {
        self.hold_freeze = hold;
    }

    pub fn config(&self) -> &AlarmConfig {
        &self.cfg
    }

    /// Puts a coil's baseline of `channel` back to `counts` (a value it had over bare
    /// ground) and ends any freeze. After a shape scan: sweeping to and fro over one
    /// object for minutes, the baseline outlasts its freeze and creeps toward the
    /// object's response; left so, bare ground beside the object reads below it by
    /// more than the threshold, a false alarm about a metre away.
    pub fn reseat(&mut self, coil: u8, channel: usize, counts: f64) {
        if let Some(c) = self.coils.get_mut(coil as usize)
            && c.samples > 0
            && counts.is_finite()
        {
            c.baseline[channel.min(2)] = counts;
            c.frozen_until_s = f64::NEG_INFINITY;
        }
    }

    /// Tracked baseline of a coil's channel, once warmed up.
    pub fn baseline(&self, coil: u8, channel: usize) -> Option<f64> {
        let c = self.coils.get(coil as usize)?;
        (c.samples > 0)
            .then(|| c.baseline.get(channel).copied())
            .flatten()
    }

    /// Feeds one reading taken with the coil at field position `(x_m, y_m)`.
    pub fn update(&mut self, r: &DetectorReading, x_m: f64, y_m: f64) -> DetectorUpdate {
        let cfg = self.cfg;
        let none = DetectorUpdate {
            statistic: 0.0,
            residual_counts: 0.0,
            detection: None,
        };
        let Some(track) = self.coils.get_mut(r.coil as usize) else {
            return none;
        };
        let ch = cfg.channel.min(2);
        let counts = r.counts.map(|c| c as f64);
        if track.samples == 0 {
            track.baseline = counts;
            track.variance = [cfg.min_sigma_counts * cfg.min_sigma_counts; 3];
            track.samples = 1;
            track.last_t_s = r.t_s;
            return none;
        }
        let dt = (r.t_s - track.last_t_s).clamp(0.0, 1.0);
        track.last_t_s = r.t_s;
        let predicted = track.baseline;
        let residual = counts[ch] - predicted[ch];
        let sigma = track.variance[ch].sqrt().max(cfg.min_sigma_counts);
        let stat = match cfg.unit {
            ThresholdUnit::Sigma => residual.abs() / sigma,
            ThresholdUnit::Counts => residual.abs(),
        };
        let warm = track.samples >= cfg.warmup_samples;
        track.samples = track.samples.saturating_add(1);
        // Track unless metal is near (or was, recently); a freeze longer than
        // `max_freeze_s` is drift, not metal, and tracking resumes.
        if stat > cfg.freeze_fraction * cfg.release && warm {
            if r.t_s >= track.frozen_until_s {
                track.freeze_start_s = r.t_s;
            }
            track.frozen_until_s = r.t_s + cfg.freeze_hold_s;
        }
        let too_long = !self.hold_freeze && r.t_s - track.freeze_start_s > cfg.max_freeze_s;
        let tracking = r.t_s >= track.frozen_until_s || !warm || too_long;
        let tau_b = if warm {
            cfg.baseline_tau_s
        } else {
            cfg.baseline_tau_s.min(0.5)
        };
        let ab = (dt / tau_b.max(1e-3)).min(1.0);
        let an = (dt / cfg.noise_tau_s.max(1e-3)).min(1.0);
        if tracking {
            for k in 0..3 {
                let d = counts[k] - predicted[k];
                track.baseline[k] += ab * d;
                track.variance[k] += an * (d * d - track.variance[k]);
            }
        }
        if !warm {
            return DetectorUpdate {
                statistic: 0.0,
                residual_counts: residual,
                detection: None,
            };
        }
        let mut detection = None;
        match track.event.as_mut() {
            None if stat >= cfg.threshold => {
                let w = (stat - cfg.release).powi(2);
                track.event = Some(Event {
                    start_s: r.t_s,
                    peak: stat,
                    peak_t_s: r.t_s,
                    wx: w * x_m,
                    wy: w * y_m,
                    w,
                });
            }
            Some(ev) => {
                if stat > cfg.release {
                    let w = (stat - cfg.release).powi(2);
                    ev.wx += w * x_m;
                    ev.wy += w * y_m;
                    ev.w += w;
                    if stat > ev.peak {
                        ev.peak = stat;
                        ev.peak_t_s = r.t_s;
                    }
                }
                if stat <= cfg.release || r.t_s - ev.start_s > cfg.max_event_s {
                    let ev = *ev;
                    track.event = None;
                    if ev.w > 0.0 {
                        detection = Some(Detection {
                            x_m: ev.wx / ev.w,
                            y_m: ev.wy / ev.w,
                            strength: ev.peak,
                            t_s: ev.peak_t_s,
                            coil: r.coil,
                        });
                    }
                }
            }
            None => {}
        }
        DetectorUpdate {
            statistic: stat,
            residual_counts: residual,
            detection,
        }
    }
}

/// A decision from the base station.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Decision {
    /// A mine: never drive over it; keep out.
    Avoid,
    /// Clutter: drive on over it.
    Ignore,
}

/// One alarm: an object the detector found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Alarm {
    pub id: u64,
    pub x_m: f64,
    pub y_m: f64,
    /// Peak statistic over all its detections.
    pub strength: f64,
    pub t_s: f64,
    pub detections: u32,
    pub decision: Option<Decision>,
}

impl Alarm {
    /// Alarms without an `ignore` decision keep the wheels away (HRATC rule).
    pub fn is_hazard(&self) -> bool {
        self.decision != Some(Decision::Ignore)
    }
}

/// All alarms of a mission, with merging of repeated detections.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AlarmBook {
    alarms: Vec<Alarm>,
    next_id: u64,
}

/// What a detection did to the book.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BookEntry {
    /// A new alarm.
    Raised(Alarm),
    /// Merged into this alarm id.
    Merged(u64),
}

impl AlarmBook {
    /// Adds a detection: merged into the nearest alarm within `merge_radius_m`, or
    /// into a much stronger alarm within twice that (a pass through the tail of a
    /// strong object's response), or else a new alarm.
    pub fn add(&mut self, d: &Detection, merge_radius_m: f64) -> BookEntry {
        let nearest = self
            .alarms
            .iter_mut()
            .map(|a| ((a.x_m - d.x_m).hypot(a.y_m - d.y_m), a))
            .filter(|(dist, a)| {
                *dist <= merge_radius_m
                    || (*dist <= 2.0 * merge_radius_m && d.strength < 0.6 * a.strength)
            })
            .min_by(|a, b| a.0.total_cmp(&b.0));
        if let Some((_, a)) = nearest {
            a.detections += 1;
            // Undecided alarms move to their strongest detection; decided ones stay put.
            if d.strength > a.strength && a.decision.is_none() {
                a.x_m = d.x_m;
                a.y_m = d.y_m;
            }
            a.strength = a.strength.max(d.strength);
            return BookEntry::Merged(a.id);
        }
        self.next_id += 1;
        let alarm = Alarm {
            id: self.next_id,
            x_m: d.x_m,
            y_m: d.y_m,
            strength: d.strength,
            t_s: d.t_s,
            detections: 1,
            decision: None,
        };
        self.alarms.push(alarm);
        BookEntry::Raised(alarm)
    }

    pub fn get(&self, id: u64) -> Option<&Alarm> {
        self.alarms.iter().find(|a| a.id == id)
    }

    pub fn get_mut(&mut self, id: u64) -> Option<&mut Alarm> {
        self.alarms.iter_mut().find(|a| a.id == id)
    }

    pub fn all(&self) -> &[Alarm] {
        &self.alarms
    }

    /// Alarms the wheels must keep away from.
    pub fn hazards(&self) -> impl Iterator<Item = &Alarm> {
        self.alarms.iter().filter(|a| a.is_hazard())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reading(t_s: f64, coil: u8, ch3: i32) -> DetectorReading {
        DetectorReading {
            t_s,
            coil,
            counts: [1000, 2000, ch3],
        }
    }

    /// Feeds a baseline with +-3 count noise, a drift, and bumps; returns detections.
    fn run(bumps: &[(f64, f64, f64)], drift_per_s: f64, seconds: f64) -> Vec<Detection> {
        let cfg = AlarmConfig {
            unit: ThresholdUnit::Sigma,
            threshold: 8.0,
            release: 4.0,
            ..AlarmConfig::default()
        };
        let mut det = AlarmDetector::new(cfg);
        let mut out = vec![];
        let n = (seconds * 30.0) as usize;
        for k in 0..n {
            let t = k as f64 / 30.0;
            let noise = [0, 3, -2, 1, -3, 2, 0, -1][k % 8] as f64;
            let mut v = 5000.0 + drift_per_s * t + noise;
            for &(t0, width, amp) in bumps {
                v += amp * (-((t - t0) / width).powi(2)).exp();
            }
            let x = 0.4 * t; // coil moving at 0.4 m/s
            if let Some(d) = det
                .update(&reading(t, 1, v.round() as i32), x, 0.0)
                .detection
            {
                out.push(d);
            }
        }
        out
    }

    #[test]
    fn one_object_gives_one_detection_at_its_peak() {
        let check = |bumps: &[(f64, f64, f64)], drift: f64, want_x: &[f64]| {
            let got = run(bumps, drift, 20.0);
            assert_eq!(got.len(), want_x.len(), "{got:?}");
            for (d, x) in got.iter().zip(want_x) {
                assert!((d.x_m - x).abs() < 0.03, "detection at {} want {x}", d.x_m);
            }
        };
        // Quiet: nothing. A 100-count bump at t = 5 s (x = 2.0 m): one detection.
        check(&[], 0.0, &[]);
        check(&[(5.0, 0.3, 100.0)], 0.0, &[2.0]);
        // Two objects 4 s apart: two detections.
        check(&[(5.0, 0.3, 100.0), (9.0, 0.3, 80.0)], 0.0, &[2.0, 3.6]);
        // A drift of 1 count/s is tracked, not an alarm; the bump still is.
        check(&[(12.0, 0.3, 100.0)], 1.0, &[4.8]);
        // Too weak (below 8 sigma of a ~2.2-count noise): nothing.
        check(&[(5.0, 0.3, 10.0)], 0.0, &[]);
    }

    /// 60 s of a coil over an object that answers 600 counts above bare ground
    /// (5,000), in counts: then 10 s back over bare ground. Returns the detections
    /// over bare ground and the baseline when the coil left the object.
    fn long_over_an_object(hold: bool, reseat: bool) -> (usize, f64) {
        let mut det = AlarmDetector::new(AlarmConfig::default());
        let mut left_at = f64::NAN;
        let mut after = 0;
        for k in 0..(75 * 30) {
            let t = f64::from(k) / 30.0;
            let over = (5.0..65.0).contains(&t);
            // Sweeping to and fro over it: its answer swings 300-900 counts.
            let v = 5000.0
                + if over {
                    600.0 + 300.0 * (t * 2.0).sin()
                } else {
                    0.0
                };
            det.hold_freeze(hold && over);
            if reseat && (t - 65.0).abs() < 1e-9 {
                det.reseat(1, 2, 5000.0);
            }
            if (t - 65.0).abs() < 1e-9 {
                left_at = det.baseline(1, 2).unwrap_or(f64::NAN);
            }
            let got = det
                .update(&reading(t, 1, v.round() as i32), t, 0.0)
                .detection;
            if t >= 66.0 && got.is_some() {
                after += 1;
            }
        }
        (after, left_at)
    }

    #[test]
    fn a_baseline_beside_a_known_object_or_after_a_scan_does_not_creep_up_to_it() {
        // Left alone the baseline gives up its freeze after `max_freeze_s`, creeps
        // toward the object's answer, and bare ground then alarms.
        let (after, base) = long_over_an_object(false, false);
        assert!(
            base > 5300.0 && after >= 1,
            "{after} detections, baseline {base}"
        );
        // Held frozen while the coil is beside the known object: it stays put.
        let (after, base) = long_over_an_object(true, false);
        assert!((base - 5000.0).abs() < 5.0 && after == 0, "{after}, {base}");
        // Or put back to the bare-ground value when the scan ends.
        let (after, _) = long_over_an_object(false, true);
        assert_eq!(after, 0);
    }

    #[test]
    fn book_merges_detections_of_one_object() {
        let mut book = AlarmBook::default();
        let d = |x: f64, y: f64, s: f64| Detection {
            x_m: x,
            y_m: y,
            strength: s,
            t_s: 0.0,
            coil: 1,
        };
        let check = |book: &mut AlarmBook, det: Detection, want: BookEntry| {
            let got = book.add(&det, 0.3);
            match (got, want) {
                (BookEntry::Raised(a), BookEntry::Raised(b)) => assert_eq!(a.id, b.id),
                (g, w) => assert_eq!(g, w),
            }
        };
        let raised = |id| {
            BookEntry::Raised(Alarm {
                id,
                x_m: 0.0,
                y_m: 0.0,
                strength: 0.0,
                t_s: 0.0,
                detections: 1,
                decision: None,
            })
        };
        check(&mut book, d(1.0, 1.0, 10.0), raised(1));
        check(&mut book, d(1.2, 1.1, 20.0), BookEntry::Merged(1));
        check(&mut book, d(2.0, 1.0, 10.0), raised(2));
        check(&mut book, d(1.9, 1.0, 5.0), BookEntry::Merged(2));
        // A weak pass 0.5 m from the strong alarm 1 is its tail; a strong one is not.
        check(&mut book, d(1.2, 1.6, 5.0), BookEntry::Merged(1));
        check(&mut book, d(1.2, 1.6, 15.0), raised(3));
        // The undecided alarm moved to its strongest detection.
        let a = book.get(1).expect("alarm 1");
        assert!((a.x_m - 1.2).abs() < 1e-12 && a.strength == 20.0 && a.detections == 3);
        assert_eq!(book.hazards().count(), 3);
        book.get_mut(2).expect("alarm 2").decision = Some(Decision::Ignore);
        assert_eq!(book.hazards().count(), 2);
    }
}
