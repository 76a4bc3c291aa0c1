//! clipgrasp-grasp (placeholder, see ARCHITECTURE.md).
