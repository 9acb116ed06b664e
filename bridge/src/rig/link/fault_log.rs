//! How a fault that comes back while the amplifiers stay off is logged, on the
//! ports that drive a rig's amplifiers themselves (SPI, HIL): in full the first
//! time, once more with a note that further repeats are only counted, then not
//! at all until the amplifiers are enabled again. A rig held off by a failsafe
//! must not log the same cause over and over.

/// How much of one kind of fault the log has been told since the amplifiers were
/// last enabled.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) enum Logged {
    #[default]
    Nothing,
    Once,
    Repeating,
}

impl Logged {
    /// The line to log for this occurrence of `why`, if any; `port` names the
    /// summary that counts the repeats (`SPI`, `HIL`).
    pub(crate) fn line(&mut self, why: String, port: &str) -> Option<String> {
        let line = match *self {
            Logged::Nothing => Some(why),
            Logged::Once => Some(format!(
                "{why} (again, with the amplifiers still off: further repeats are counted \
                 in the {port} summary's faults, not logged)"
            )),
            Logged::Repeating => None,
        };
        *self = match *self {
            Logged::Nothing => Logged::Once,
            _ => Logged::Repeating,
        };
        line
    }
}
