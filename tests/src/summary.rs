//! The harness's outputs as typed values: `summary.json` (the parts the report and the tests
//! use), `events.jsonl` and `state.csv`.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Deserializer, Serialize};

/// A number that the harness may have written as `null` (a NaN or infinity in its summary).
fn num<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Metrics of one reference step (the first is the initial hover reference).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepMetrics {
    pub index: usize,
    #[serde(deserialize_with = "num")]
    pub start_s: f64,
    #[serde(deserialize_with = "num")]
    pub end_s: f64,
    /// Reference position of the step, m (world z-up).
    pub target_m: [f64; 3],
    /// Distance from the previous reference, m.
    #[serde(deserialize_with = "num")]
    pub step_m: f64,
    /// 10-90 % rise time, s.
    pub rise_time_s: Option<f64>,
    /// Time to enter and stay in the settling band, s.
    pub settling_time_s: Option<f64>,
    #[serde(deserialize_with = "num")]
    pub settling_band_m: f64,
    pub overshoot_pct: Option<f64>,
    /// Mean position error over the step's last second, m.
    #[serde(deserialize_with = "num")]
    pub steady_state_error_m: f64,
    #[serde(deserialize_with = "num")]
    pub rms_position_error_m: f64,
    #[serde(deserialize_with = "num")]
    pub rms_attitude_error_rad: f64,
    #[serde(deserialize_with = "num")]
    pub max_position_error_m: f64,
}

/// Whole-run metrics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlightMetrics {
    pub steps: Vec<StepMetrics>,
    #[serde(deserialize_with = "num")]
    pub rms_position_error_m: f64,
    #[serde(deserialize_with = "num")]
    pub rms_attitude_error_rad: f64,
    #[serde(deserialize_with = "num")]
    pub peak_tilt_rad: f64,
    #[serde(deserialize_with = "num")]
    pub armed_time_s: f64,
}

/// How the scenario's trajectory was tracked (the harness's `tracking` object): over the
/// trajectory's span on the clock of the arm acknowledgement. Numbers the harness could not
/// compute (never armed, no samples) read as NaN.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackingMetrics {
    /// The operator streamed the trajectory (false: the firmware flew its own).
    pub streamed: bool,
    pub waypoints: usize,
    /// Flight time of the arm acknowledgement, s.
    pub arm_ack_s: Option<f64>,
    /// The span in flight time, s.
    #[serde(deserialize_with = "num")]
    pub start_s: f64,
    #[serde(deserialize_with = "num")]
    pub end_s: f64,
    pub samples: usize,
    #[serde(deserialize_with = "num")]
    pub armed_fraction: f64,
    #[serde(deserialize_with = "num")]
    pub position_rms_m: f64,
    #[serde(deserialize_with = "num")]
    pub position_worst_m: f64,
    #[serde(deserialize_with = "num3")]
    pub position_rms_xyz_m: [f64; 3],
    /// Roll, pitch, yaw of `R_refᵀ R`, rad.
    #[serde(deserialize_with = "num3")]
    pub attitude_rms_rpy_rad: [f64; 3],
    #[serde(deserialize_with = "num3")]
    pub attitude_worst_rpy_rad: [f64; 3],
    /// Geodesic attitude error, rad.
    #[serde(deserialize_with = "num")]
    pub attitude_rms_rad: f64,
    #[serde(deserialize_with = "num")]
    pub attitude_worst_rad: f64,
    /// The delay in [0, 0.5] s that best aligns the flown path with the reference, s.
    #[serde(deserialize_with = "num")]
    pub lag_s: f64,
    #[serde(deserialize_with = "num")]
    pub position_rms_at_lag_m: f64,
}

/// Three numbers, any of which may be `null`.
fn num3<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    Ok(<[Option<f64>; 3]>::deserialize(d)?.map(|x| x.unwrap_or(f64::NAN)))
}

/// The harness's counters of one link: its own type, read back from its JSON.
pub use fahex_sim::mavio::LinkStats;

/// The harness's end-of-run summary (`summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HarnessSummary {
    #[serde(deserialize_with = "num")]
    pub sim_time_s: f64,
    pub metrics: FlightMetrics,
    /// With a trajectory: how it was tracked (absent in older summaries and without one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tracking: Option<TrackingMetrics>,
    #[serde(deserialize_with = "num")]
    pub saturation_time_s: f64,
    pub failsafe_events: usize,
    pub setpoints_accepted: u64,
    pub setpoints_rejected: u64,
    /// PX4 protocol: ODOMETRY the harness's low level received (absent in older summaries).
    #[serde(default)]
    pub odometry_received: u64,
    /// With PX4 SITL as the low level: the lockstep counters of the simulator link.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub px4_sim: Option<fahex_sim::px4sim::Px4SimStats>,
    pub mocap_captured: u64,
    pub mocap_dropouts: u64,
    pub touchdowns: usize,
    #[serde(deserialize_with = "num")]
    pub max_touchdown_speed_m_s: f64,
    pub armed_at_end: bool,
    pub final_position_m: [f64; 3],
    pub final_rpy_rad: [f64; 3],
    pub links: BTreeMap<String, LinkStats>,
}

/// One line of `events.jsonl`: time, source (`lowlevel`, `operator`, `plant`, `fault`) and the
/// event's own fields (`event` names it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    pub t_s: f64,
    pub source: String,
    #[serde(flatten)]
    pub detail: serde_json::Map<String, serde_json::Value>,
}

impl Event {
    /// The `event` field.
    pub fn name(&self) -> &str {
        self.detail
            .get("event")
            .and_then(|v| v.as_str())
            .unwrap_or("")
    }

    /// A string field of the event.
    pub fn field(&self, key: &str) -> Option<&str> {
        self.detail.get(key).and_then(|v| v.as_str())
    }
}

/// Reads `events.jsonl`.
pub fn read_events(path: &Path) -> std::io::Result<Vec<Event>> {
    let text = std::fs::read_to_string(path)?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).map_err(std::io::Error::other))
        .collect()
}

/// Reads `summary.json`.
pub fn read_summary(path: &Path) -> std::io::Result<HarnessSummary> {
    let text = std::fs::read_to_string(path)?;
    serde_json::from_str(&text).map_err(std::io::Error::other)
}

/// One row of `state.csv` (the columns the tests use).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateRow {
    pub t_s: f64,
    /// Position, m (world z-up).
    pub position_m: [f64; 3],
    /// Roll, pitch, yaw of the body in the world frame (z up), rad.
    pub rpy_rad: [f64; 3],
    /// Produced rotor thrusts, N.
    pub thrust_n: [f64; 6],
    /// Rotor thrusts the low-level controller commands, N.
    pub thrust_cmd_n: [f64; 6],
    pub armed: bool,
    pub landed: bool,
}

/// Reads `state.csv`, finding its columns by the names in its header line.
pub fn read_state(path: &Path) -> std::io::Result<Vec<StateRow>> {
    let text = std::fs::read_to_string(path)?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| std::io::Error::other(format!("{}: no column {name}", path.display())))
    };
    let t = col("t_s")?;
    let pos = [col("x_m")?, col("y_m")?, col("z_m")?];
    let rpy = [col("roll_rad")?, col("pitch_rad")?, col("yaw_rad")?];
    let mut thrust = [0; 6];
    let mut cmd = [0; 6];
    for k in 0..6 {
        thrust[k] = col(&format!("f{}_n", k + 1))?;
        cmd[k] = col(&format!("cmd{}_n", k + 1))?;
    }
    let (armed, landed) = (col("armed")?, col("landed")?);
    let mut rows = Vec::new();
    for line in lines {
        let v: Vec<f64> = line
            .split(',')
            .map(|x| x.trim().parse::<f64>().unwrap_or(f64::NAN))
            .collect();
        if v.len() < header.len() {
            continue;
        }
        rows.push(StateRow {
            t_s: v[t],
            position_m: pos.map(|i| v[i]),
            rpy_rad: rpy.map(|i| v[i]),
            thrust_n: thrust.map(|i| v[i]),
            thrust_cmd_n: cmd.map(|i| v[i]),
            armed: v[armed] != 0.0,
            landed: v[landed] != 0.0,
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_harness_summary_parses_with_nulls_for_non_finite_numbers() {
        let sc = fahex_sim::scenario::Scenario {
            duration_s: 0.5,
            ..fahex_sim::scenario::Scenario::default()
        };
        let mut sim = fahex_sim::sim::Sim::new(sc).unwrap();
        sim.run_until(500_000);
        let v = serde_json::to_value(sim.summary(BTreeMap::new())).unwrap();
        let mut s: HarnessSummary = serde_json::from_value(v.clone()).unwrap();
        assert!((s.sim_time_s - 0.5).abs() < 1e-3);
        assert!(!s.armed_at_end);
        let mut v = v;
        v["metrics"]["rms_position_error_m"] = serde_json::Value::Null;
        s = serde_json::from_value(v).unwrap();
        assert!(s.metrics.rms_position_error_m.is_nan());
        assert!(s.tracking.is_none());
    }

    #[test]
    fn the_tracking_block_is_read_back_with_nulls() {
        let sc = fahex_sim::scenario::Scenario::from_toml(
            "duration_s = 0.5\n\
             [[operator.trajectory]]\nt_s = 1.0\nposition_m = [0.0, 0.0, 0.8]\n\
             [[operator.trajectory]]\nt_s = 2.0\nposition_m = [0.5, 0.0, 0.8]\n",
            "x",
        )
        .unwrap();
        let mut sim = fahex_sim::sim::Sim::new(sc).unwrap();
        sim.run_until(500_000);
        let v = serde_json::to_value(sim.summary(BTreeMap::new())).unwrap();
        let s: HarnessSummary = serde_json::from_value(v).unwrap();
        // Never armed in half a second: counted, not scored.
        let t = s.tracking.unwrap();
        assert_eq!((t.waypoints, t.samples, t.arm_ack_s), (2, 0, None));
        assert!(t.streamed && t.position_rms_m.is_nan() && t.position_rms_xyz_m[1].is_nan());
    }

    #[test]
    fn link_counters_round_trip_and_missing_ones_read_as_zero() {
        let stats = LinkStats {
            bytes_in: 100,
            frames_in: 7,
            crc_errors: 1,
            unknown_messages: 2,
            parse_errors: 3,
            sequence_gaps: 4,
            tx_dropped: 5,
            injected_rx_bytes: 9,
            ..LinkStats::default()
        };
        let mut v = serde_json::to_value(stats).unwrap();
        assert_eq!(
            serde_json::from_value::<LinkStats>(v.clone()).unwrap(),
            stats
        );
        assert_eq!(stats.dropped_frames(), 1 + 2 + 3 + 4 + 5);
        v.as_object_mut().unwrap().remove("injected_rx_bytes");
        let back: LinkStats = serde_json::from_value(v).unwrap();
        assert_eq!(back.injected_rx_bytes, 0);
        assert_eq!(back.bytes_in, 100);
    }

    #[test]
    fn state_columns_are_found_by_name() {
        let dir = std::env::temp_dir().join(format!("fahex-e2e-state-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let sc = fahex_sim::scenario::Scenario {
            duration_s: 0.2,
            ..fahex_sim::scenario::Scenario::default()
        };
        let mut sim = fahex_sim::sim::Sim::new(sc).unwrap();
        let path = dir.join("state.csv");
        sim.set_log(Box::new(std::fs::File::create(&path).unwrap()))
            .unwrap();
        sim.run_until(200_000);
        let _ = sim.summary(BTreeMap::new());
        let rows = read_state(&path).unwrap();
        assert!(rows.len() >= 10, "{}", rows.len());
        let last = rows.last().unwrap();
        assert!((last.t_s - 0.2).abs() < 0.02);
        assert_eq!(last.position_m, [0.0; 3]);
        assert!(!last.armed && last.landed);
        assert_eq!(last.thrust_cmd_n, [0.0; 6]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
