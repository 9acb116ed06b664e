//! What the daemon tells the vehicle side: the latest snapshot and status texts.

/// The daemon's safety state, shown in HEARTBEAT.
///
/// | state      | `base_mode` armed bit (128) | `system_status`      |
/// |------------|-----------------------------|----------------------|
/// | `Disarmed` | clear                       | `MAV_STATE_STANDBY`  |
/// | `Armed`    | set                         | `MAV_STATE_ACTIVE`   |
/// | `Failsafe` | clear (voltages cut)        | `MAV_STATE_CRITICAL` |
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum VehicleState {
    #[default]
    Disarmed,
    Armed,
    Failsafe,
}

/// Health counters of the rig link (cumulative since start), reported in SYS_STATUS.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RigLinkHealth {
    /// Frames decoded from the rig.
    pub frames_in: u64,
    /// Frames sent to the rig.
    pub frames_out: u64,
    /// Frames with a bad CRC.
    pub crc_errors: u64,
    /// Bytes or frames that did not frame (bad COBS, wrong length, unknown type).
    pub framing_errors: u64,
    /// Samples missing according to the rig's sequence numbers.
    pub drops: u64,
}

impl RigLinkHealth {
    /// CRC plus framing errors.
    pub fn errors(&self) -> u64 {
        self.crc_errors.saturating_add(self.framing_errors)
    }
}

/// One snapshot of the control loop, published through a `watch` channel.
///
/// `Copy` and allocation-free so that publishing costs the loop one short lock and a
/// memcpy. Angles in rad, rates in rad/s, voltages in V.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Telemetry {
    /// Increments with every snapshot published; lets the vehicle side count how many
    /// snapshots were superseded before it sent one.
    pub seq: u64,
    /// Daemon time in seconds since it started (becomes `time_boot_ms`): the host's
    /// clock at publishing, never the device's, so it goes on when samples stop.
    pub t_s: f64,
    pub state: VehicleState,
    /// No sample has come for longer than the sample timeout (or none yet): the
    /// angles, rates and voltages below are the last known, not the rig's now. The
    /// streams then send no ATTITUDE and no sample values, but the named value
    /// `STALE` (1), beside HEARTBEAT, SYS_STATUS and SYSTEM_TIME as ever.
    pub stale: bool,
    /// Estimated pitch θ̂ and its rate.
    pub theta: f32,
    pub theta_dot: f32,
    /// Estimated yaw ψ̂ and its rate (ATTITUDE wraps yaw into ±π).
    pub psi: f32,
    pub psi_dot: f32,
    /// References.
    pub theta_ref: f32,
    pub psi_ref: f32,
    /// Online estimates of the direct actuator gains k_pp, k_yy.
    pub kpp_hat: f32,
    pub kyy_hat: f32,
    /// Applied pitch and yaw motor voltages.
    pub vp: f32,
    pub vy: f32,
    /// Trace of the EKF covariance: the estimator's health at a glance.
    pub ekf_trace_p: f32,
    pub link: RigLinkHealth,
    /// 99th percentile of the loop's compute time, and its period, in µs
    /// (their ratio is SYS_STATUS `load`).
    pub loop_p99_us: f32,
    pub loop_period_us: f32,
    /// The Quanser panel's motor currents (A) `[pitch motor, yaw motor]` where the link
    /// carries them (SPI); sent as the named values `I_PITCH_A`, `I_YAW_A`.
    pub motor_current_a: Option<[f64; 2]>,
    /// What a HIL board (the Aero 2) reads beyond the angles: currents in A and the
    /// tachometer rates (named values `I_PITCH_A`, `I_YAW_A`, `RATE_P`, `RATE_Y`),
    /// the gyro (SCALED_IMU).
    pub board: Option<crate::rig::link::BoardReadings>,
    /// The identification monitor's verdict, when the daemon has one: sent in
    /// NAV_CONTROLLER_OUTPUT and as an INFO text when it changes.
    pub identification: Option<Identification>,
}

/// The identification monitor's verdict on the gain estimates (docs/tuning.md), as
/// MAVLink carries it: its number in NAV_CONTROLLER_OUTPUT `wp_dist` and its name in
/// the INFO text on a change. The one table of both, for the daemon and the ground.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Identification {
    #[default]
    Learning,
    Identified,
    Lost,
}

impl Identification {
    const ALL: [Identification; 3] = [
        Identification::Learning,
        Identification::Identified,
        Identification::Lost,
    ];

    /// Charted in NAV_CONTROLLER_OUTPUT `wp_dist` (see `docs/mavlink.md`).
    pub const fn code(self) -> u8 {
        match self {
            Identification::Learning => 0,
            Identification::Identified => 1,
            Identification::Lost => 2,
        }
    }

    /// Shown in the STATUSTEXT on a change, the CSV and the status lines.
    pub const fn name(self) -> &'static str {
        match self {
            Identification::Learning => "learning",
            Identification::Identified => "identified",
            Identification::Lost => "lost",
        }
    }

    /// The verdict a `wp_dist` carries, if it is one.
    pub fn from_code(code: u16) -> Option<Identification> {
        Self::ALL.into_iter().find(|i| u16::from(i.code()) == code)
    }
}

/// MAVLink severities, most severe first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Severity {
    Emergency,
    Alert,
    Critical,
    Error,
    Warning,
    Notice,
    Info,
    Debug,
}

/// A line for the ground station's message log (STATUSTEXT), e.g. for a safety
/// transition. Texts over 50 bytes are split into chunks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StatusText {
    pub severity: Severity,
    pub text: String,
}

impl StatusText {
    pub fn new(severity: Severity, text: impl Into<String>) -> Self {
        Self {
            severity,
            text: text.into(),
        }
    }
}
