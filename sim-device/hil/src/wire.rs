//! What the stand-in library and the simulated board say to each other: one JSON object
//! per line over a Unix stream socket, a [`Request`] answered by one [`Response`].

use serde::{Deserialize, Serialize};

/// The environment variable naming the board's socket (`aero-sim-device --hil-board`).
pub const BOARD_ENV: &str = "AERO_HIL_BOARD";

/// The environment variable with the faults the stand-in library injects, comma
/// separated: `refuse_led_expiry` (`hil_watchdog_set_other_expiration_state`
/// refused), `nan_currents` (the analog inputs read NaN), `stall_read=N:MS` (the N-th
/// read, task or immediate, takes MS ms: a stalled port thread), `hang_read=N` (the
/// N-th read never returns, whatever the host does: a hung USB call),
/// `block_read=N` (the N-th read waits until `hil_task_stop`: a board that stopped
/// sampling).
pub const FAULTS_ENV: &str = "AERO_HIL_STANDIN_FAULTS";

/// A HIL call, as the board serves it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
pub enum Request {
    /// `hil_open`.
    Open {
        /// The card type.
        card_type: String,
        /// The identifier, verbatim.
        identifier: String,
    },
    /// Another connection of the card `hil_open` answered with `token`: the library
    /// opens one per call made while its others are busy (a `hil_task_stop` while a
    /// read waits), as a real card serves calls from several threads.
    Join {
        /// `hil_open`'s answer.
        token: i32,
    },
    /// `hil_close`.
    Close,
    /// `hil_get_string_property`.
    StringProperty {
        /// The `t_hil_string_property`.
        property: i32,
    },
    /// `hil_set_encoder_counts`.
    SetEncoderCounts {
        /// Channels.
        channels: Vec<u32>,
        /// Counts.
        counts: Vec<i32>,
    },
    /// `hil_set_digital_directions` (inputs, outputs).
    SetDigitalDirections {
        /// Lines made inputs.
        inputs: Vec<u32>,
        /// Lines made outputs.
        outputs: Vec<u32>,
    },
    /// `hil_set_encoder_quadrature_mode`.
    SetQuadrature {
        /// Channels.
        channels: Vec<u32>,
        /// `t_encoder_quadrature_mode` per channel (4: `ENCODER_QUADRATURE_4X`).
        modes: Vec<i32>,
    },
    /// `hil_read`.
    Read {
        /// Analog inputs.
        analog: Vec<u32>,
        /// Encoders.
        encoder: Vec<u32>,
        /// Other inputs.
        other: Vec<u32>,
    },
    /// `hil_write` (digital as 0/1).
    Write {
        /// Analog outputs and volts.
        analog: Vec<(u32, f64)>,
        /// Digital outputs and levels.
        digital: Vec<(u32, bool)>,
        /// Other outputs and values.
        other: Vec<(u32, f64)>,
    },
    /// `hil_task_create_reader`.
    CreateReader {
        /// The buffer (samples).
        samples_in_buffer: u32,
        /// Analog inputs.
        analog: Vec<u32>,
        /// Encoders.
        encoder: Vec<u32>,
        /// Other inputs.
        other: Vec<u32>,
    },
    /// `hil_task_set_buffer_overflow_mode`.
    OverflowMode {
        /// The `t_buffer_overflow_mode`.
        mode: i32,
    },
    /// `hil_task_start`.
    TaskStart {
        /// The `t_clock`.
        clock: i32,
        /// Samples per second.
        frequency: f64,
        /// Samples to take (`u32::MAX`: until stopped).
        num_samples: u32,
    },
    /// `hil_task_read` of one sample.
    TaskRead,
    /// `hil_task_get_buffer_overflows`.
    Overflows,
    /// `hil_task_stop`.
    TaskStop,
    /// `hil_task_delete`.
    TaskDelete,
    /// `hil_watchdog_set_*_expiration_state`, all kinds at once (digital states as
    /// `t_digital_state`).
    WatchdogExpiration {
        /// Analog outputs and volts.
        analog: Vec<(u32, f64)>,
        /// Digital outputs and states.
        digital: Vec<(u32, i32)>,
        /// Other outputs and values.
        other: Vec<(u32, f64)>,
    },
    /// `hil_watchdog_start`.
    WatchdogStart {
        /// Seconds.
        timeout: f64,
    },
    /// `hil_watchdog_reload`.
    WatchdogReload,
    /// `hil_watchdog_is_expired`.
    WatchdogIsExpired,
    /// `hil_watchdog_stop`.
    WatchdogStop,
    /// `hil_watchdog_clear`.
    WatchdogClear,
}

/// The board's answer.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Response {
    /// The call's `t_error` (or its value, e.g. a reload's 1 or 0).
    pub r: i32,
    /// The board's text for a negative `r`, or a string property.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub text: Option<String>,
    /// Analog inputs read.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub analog: Vec<f64>,
    /// Encoder counts read.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub encoder: Vec<i32>,
    /// Other inputs read.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub other: Vec<f64>,
}

impl Response {
    /// A bare result.
    pub fn r(r: i32) -> Response {
        Response {
            r,
            ..Response::default()
        }
    }

    /// A failure with its text.
    pub fn error(code: i32, text: impl Into<String>) -> Response {
        Response {
            r: code,
            text: Some(text.into()),
            ..Response::default()
        }
    }
}

/// Error codes of the stand-in. `QERR_BOARD_ALREADY_OPEN` is Quanser's number; the
/// others are the stand-in's own (Quanser's numbers for them are not known here).
pub mod code {
    /// `-QERR_BOARD_ALREADY_OPEN`: another process has the board open.
    pub const BOARD_ALREADY_OPEN: i32 = -1073;
    /// The stand-in's: the board does not serve this card type.
    pub const UNKNOWN_CARD_TYPE: i32 = -9001;
    /// The stand-in's: no board is listening at the socket.
    pub const NO_BOARD: i32 = -9002;
    /// The stand-in's: the board's connection failed mid-call.
    pub const BOARD_LOST: i32 = -9003;
    /// The stand-in's: a call on a card or task that is not open.
    pub const INVALID: i32 = -9004;
    /// The stand-in's: a buffer overflowed in `error` mode.
    pub const OVERFLOW: i32 = -9005;
    /// The stand-in's: the watchdog expired, and the card refuses access to the
    /// hardware until `hil_watchdog_clear` (as `hil.h` says a real card does).
    pub const WATCHDOG_PROTECTED: i32 = -9006;
    /// The stand-in's: a call the settings ([`super::FAULTS_ENV`]) make it refuse.
    pub const REFUSED: i32 = -9007;
    /// The stand-in's: a task read the host stopped (`hil_task_stop`).
    pub const TASK_STOPPED: i32 = -9008;
    /// `-QERR_HIL_WATCHDOG_CLEAR`: `hil_watchdog_clear` with nothing to clear (the
    /// number QUARC's generated code treats as harmless).
    pub const WATCHDOG_NOTHING_TO_CLEAR: i32 = -599;
}
