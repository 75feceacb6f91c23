//! `[io]`: which io backend the io process runs.
//!
//! Each backend other than the simulator adds its own sub-table here
//! (`[io.px4_sim]`, `[io.linux]`), required when it is selected and refused
//! otherwise.

use serde::{Deserialize, Serialize};

/// The io process's backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IoBackendKind {
    /// Kestrel's own plant and sensor models (`kestrel_nodes::IoSim`), default.
    #[default]
    Sim,
}

/// `[io]`: the io backend and its settings.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IoSection {
    /// `"sim"` (default).
    #[serde(default)]
    pub backend: IoBackendKind,
}
