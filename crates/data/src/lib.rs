//! clipgrasp-data (placeholder, see ARCHITECTURE.md).
