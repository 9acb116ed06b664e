//! The rig wire protocol (see `docs/protocol.md`). Not written yet.
