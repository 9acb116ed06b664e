//! Starting and stopping the real binaries.
