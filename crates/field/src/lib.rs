//! clipgrasp-field (placeholder, see ARCHITECTURE.md).
