//! The live topics: what `aero run --foxglove` serves and `--record FILE.mcap`
//! stores beside every sample, each a JSON message with a JSON Schema made from
//! the struct that fills it (`schemars`), so a topic's fields are its struct's.
//!
//! - `/aero/loop` ([`SignalColumns`]): the record's first columns — θ, ψ as
//!   measured, the estimates, the gains, the voltages, the references.
//! - `/aero/identification` ([`Identification`]): every parameter the EKF can
//!   identify with its σ (absent for one that is held, not a state), the
//!   monitor's verdict, the friction, the NIS and the innovations.
//! - `/aero/safety` ([`Safety`]): the safety state, the device's status bits,
//!   the estimator's health.
//! - `/aero/link` ([`LinkHealth`]): the rig link's counters, the loop's p99 and
//!   the snapshots the publisher skipped.
//!
//! Every message is built from a [`Snapshot`]: the loop hands one over every
//! [`SNAPSHOT_EVERY`](crate::daemon::run) samples, as it does MAVLink's.

use aero_bridge::rig::link::LinkCounters;
use aero_model::ekf::{Ekf, ParamKind};
use aero_model::monitor::IdState;
use schemars::JsonSchema;
use serde::Serialize;

use crate::pipeline::core::LoopRow;
use crate::pipeline::safety::SafetyState;
use crate::record::SignalColumns;

/// What the loop hands the live side: `Copy`, so the hand-off is a copy under a
/// lock and never waits on a client.
#[derive(Clone, Copy, Debug, Default)]
pub struct Snapshot {
    /// Counts the snapshots made: a gap is one the publisher skipped.
    pub seq: u64,
    pub row: LoopRow,
    /// `k_pp, k_yy, k_py, k_yp, f_p, f_y`: the estimate, or the held value.
    pub params: [f64; 6],
    /// Their variances, for those that are EKF states.
    pub variances: [Option<f64>; 6],
    pub identified_at_s: Option<f64>,
    pub state: Option<SafetyState>,
    pub estimator_resets: u64,
    pub link: LinkCounters,
    pub loop_p99_us: f64,
}

/// The EKF's parameters in [`Snapshot::params`] order (the filter's own slots).
const PARAMS: [ParamKind; 6] = [
    ParamKind::KPp,
    ParamKind::KYy,
    ParamKind::KPy,
    ParamKind::KYp,
    ParamKind::FrictionP,
    ParamKind::FrictionY,
];

impl Snapshot {
    /// The parameters and their variances of `ekf`.
    pub fn params_of(ekf: &Ekf) -> ([f64; 6], [Option<f64>; 6]) {
        let g = ekf.all_gains();
        let [f_p, f_y] = ekf.friction();
        (
            [g.k_pp, g.k_yy, g.k_py, g.k_yp, f_p, f_y],
            PARAMS.map(|k| ekf.param_variance(k)),
        )
    }
}

/// One identified (or held) parameter.
#[derive(Serialize, JsonSchema)]
pub struct Estimate {
    /// The estimate, or the configured value when it is not identified.
    pub value: f64,
    /// Its standard deviation from the EKF's covariance; absent when the
    /// parameter is held (not a state of the filter).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sigma: Option<f64>,
}

/// `/aero/identification`: what the EKF has learnt of the rig.
#[derive(Serialize, JsonSchema)]
pub struct Identification {
    /// Device time (s).
    pub t: f64,
    /// Direct gains (N m/V), eq. 7-8's k_pp and k_yy.
    pub k_pp: Estimate,
    pub k_yy: Estimate,
    /// Cross gains (N m/V): identified with `ekf.identify = "all"`.
    pub k_py: Estimate,
    pub k_yp: Estimate,
    /// Coulomb friction torques (N m): identified with `ekf.friction = true`.
    pub friction_p: Estimate,
    pub friction_y: Estimate,
    /// The identification monitor's verdict: learning, identified or lost.
    pub verdict: &'static str,
    /// The same as a number to plot: 0 learning, 1 identified, 2 lost.
    pub verdict_code: u8,
    /// When the monitor first said identified (device time, s).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub identified_at_s: Option<f64>,
    /// Normalised innovation squared (χ² with 2 degrees of freedom).
    pub nis: f64,
    /// This sample's innovations (rad) and their variances (rad²).
    pub innovation_theta: f64,
    pub innovation_psi: f64,
    pub innovation_var_theta: f64,
    pub innovation_var_psi: f64,
    /// Trace of the EKF covariance.
    pub trace_p: f64,
}

/// `/aero/safety`: the safety state machine and what it watches.
#[derive(Serialize, JsonSchema)]
pub struct Safety {
    pub t: f64,
    /// DISARMED, ARMED or FAILSAFE ("-" before the first sample).
    pub state: String,
    /// The same as a number to plot: 0 disarmed, 1 armed, 2 failsafe, -1 none yet.
    pub state_code: i8,
    /// The device's status bits of the last sample.
    pub status: u8,
    /// The law's voltage hit its limit.
    pub saturated: bool,
    /// The decoupling matrix was near-singular and regularised.
    pub regularised: bool,
    /// Trace of the EKF covariance (the divergence check's input).
    pub trace_p: f64,
    /// Times the estimator was reset since the start.
    pub estimator_resets: u64,
}

/// `/aero/link`: the rig link's health and the loop's timing.
#[derive(Serialize, JsonSchema)]
pub struct LinkHealth {
    pub t: f64,
    pub frames_in: u64,
    pub frames_out: u64,
    pub crc_errors: u64,
    pub framing_errors: u64,
    pub malformed: u64,
    /// Sequence numbers skipped (lost samples or commands).
    pub seq_gaps: u64,
    pub out_of_order: u64,
    /// The loop's compute time, 99th percentile (µs).
    pub loop_p99_us: f64,
    /// Snapshots the publisher skipped since the start (it fell behind the loop).
    pub snapshots_skipped: u64,
}

/// A live topic: its name and the name of its schema.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Topic {
    pub name: &'static str,
    pub schema_name: &'static str,
}

pub const LOOP: Topic = Topic {
    name: "/aero/loop",
    schema_name: "aero.Loop",
};
pub const IDENTIFICATION: Topic = Topic {
    name: "/aero/identification",
    schema_name: "aero.Identification",
};
pub const SAFETY: Topic = Topic {
    name: "/aero/safety",
    schema_name: "aero.Safety",
};
pub const LINK: Topic = Topic {
    name: "/aero/link",
    schema_name: "aero.LinkHealth",
};

/// Every live topic, in the order [`messages`] gives them.
pub const TOPICS: [Topic; 4] = [LOOP, IDENTIFICATION, SAFETY, LINK];

/// A JSON Schema of `T` as Foxglove takes it (draft 7, subschemas inlined: it
/// follows no references).
pub fn schema_of<T: JsonSchema>() -> Vec<u8> {
    let generator = schemars::generate::SchemaSettings::draft07()
        .with(|s| s.inline_subschemas = true)
        .into_generator();
    serde_json::to_vec(&generator.into_root_schema_for::<T>()).unwrap_or_default()
}

/// The schemas of [`TOPICS`], in that order.
pub fn schemas() -> [Vec<u8>; 4] {
    [
        schema_of::<SignalColumns>(),
        schema_of::<Identification>(),
        schema_of::<Safety>(),
        schema_of::<LinkHealth>(),
    ]
}

fn estimate(s: &Snapshot, i: usize) -> Estimate {
    Estimate {
        value: s.params[i],
        sigma: s.variances[i].map(|v| v.max(0.0).sqrt()),
    }
}

fn verdict_code(v: IdState) -> u8 {
    crate::daemon::telemetry::identification(v).code()
}

/// The messages of [`TOPICS`] for one snapshot, JSON, in that order;
/// `skipped`: the snapshots the publisher has skipped so far.
pub fn messages(s: &Snapshot, skipped: u64) -> [Vec<u8>; 4] {
    let r = &s.row;
    let id = Identification {
        t: r.t,
        k_pp: estimate(s, 0),
        k_yy: estimate(s, 1),
        k_py: estimate(s, 2),
        k_yp: estimate(s, 3),
        friction_p: estimate(s, 4),
        friction_y: estimate(s, 5),
        verdict: r.id_state.name(),
        verdict_code: verdict_code(r.id_state),
        identified_at_s: s.identified_at_s,
        nis: r.nis,
        innovation_theta: r.innovation[0],
        innovation_psi: r.innovation[1],
        innovation_var_theta: r.innovation_var[0],
        innovation_var_psi: r.innovation_var[1],
        trace_p: r.trace_p,
    };
    let safety = Safety {
        t: r.t,
        state: crate::record::state_text(s.state),
        state_code: match s.state {
            None => -1,
            Some(SafetyState::Disarmed) => 0,
            Some(SafetyState::Armed) => 1,
            Some(SafetyState::Failsafe) => 2,
        },
        status: r.status_bits,
        saturated: r.saturated,
        regularised: r.regularised,
        trace_p: r.trace_p,
        estimator_resets: s.estimator_resets,
    };
    let c = &s.link;
    let link = LinkHealth {
        t: r.t,
        frames_in: c.frames_in,
        frames_out: c.frames_out,
        crc_errors: c.crc_errors,
        framing_errors: c.framing_errors,
        malformed: c.malformed,
        seq_gaps: c.seq_gaps,
        out_of_order: c.out_of_order,
        loop_p99_us: s.loop_p99_us,
        snapshots_skipped: skipped,
    };
    // Serializing these structs cannot fail (no maps with non-string keys).
    [
        serde_json::to_vec(&SignalColumns::new(r)).unwrap_or_default(),
        serde_json::to_vec(&id).unwrap_or_default(),
        serde_json::to_vec(&safety).unwrap_or_default(),
        serde_json::to_vec(&link).unwrap_or_default(),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The field names a schema declares at its top level.
    fn fields(schema: &[u8]) -> Vec<String> {
        let v: serde_json::Value = serde_json::from_slice(schema).unwrap();
        let mut names: Vec<String> = v["properties"]
            .as_object()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        names.sort();
        names
    }

    #[test]
    fn every_message_has_the_fields_its_schema_declares() {
        let mut s = Snapshot::default();
        s.variances[0] = Some(4e-6);
        s.params[0] = 0.0137;
        s.state = Some(SafetyState::Armed);
        s.identified_at_s = Some(3.0);
        for ((topic, schema), msg) in TOPICS.iter().zip(schemas()).zip(messages(&s, 0)) {
            let v: serde_json::Value = serde_json::from_slice(&msg).unwrap();
            let mut got: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
            got.sort();
            assert_eq!(got, fields(&schema), "{}", topic.name);
        }
        let id: serde_json::Value = serde_json::from_slice(&messages(&s, 0)[1]).unwrap();
        assert_eq!(id["k_pp"]["value"], 0.0137);
        assert!((id["k_pp"]["sigma"].as_f64().unwrap() - 2e-3).abs() < 1e-12);
        // A held parameter has no σ.
        assert!(id["k_py"].get("sigma").is_none());
        let safety: serde_json::Value = serde_json::from_slice(&messages(&s, 0)[2]).unwrap();
        assert_eq!(
            (&safety["state"], &safety["state_code"]),
            (&serde_json::json!("ARMED"), &serde_json::json!(1))
        );
    }

    #[test]
    fn the_loop_topic_is_the_records_signal_columns() {
        let mut w = csv::Writer::from_writer(Vec::new());
        w.serialize(SignalColumns::new(&LoopRow::default()))
            .unwrap();
        let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
        let mut columns: Vec<String> = text
            .lines()
            .next()
            .unwrap()
            .split(',')
            .map(String::from)
            .collect();
        columns.sort();
        assert_eq!(columns, fields(&schemas()[0]));
    }
}
