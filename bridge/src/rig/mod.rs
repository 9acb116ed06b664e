//! The link to the rig: its wire protocol and its transports.

pub mod proto;
