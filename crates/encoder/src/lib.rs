//! clipgrasp-encoder (placeholder, see ARCHITECTURE.md).
