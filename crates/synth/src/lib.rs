//! clipgrasp-synth (placeholder, see ARCHITECTURE.md).
