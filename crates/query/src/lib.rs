//! clipgrasp-query (placeholder, see ARCHITECTURE.md).
