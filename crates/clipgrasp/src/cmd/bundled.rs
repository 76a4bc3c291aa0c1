//! The compact CLIP trained on generated scenes (`models/clipgrasp-tiny`, see its README), built
//! into the binary so that `clipgrasp demo` runs offline from any folder.

/// `(file name, bytes)` of the bundled model folder.
pub const FILES: [(&str, &[u8]); 4] = [
    (
        "config.json",
        include_bytes!("../../../../models/clipgrasp-tiny/config.json"),
    ),
    (
        "model.safetensors",
        include_bytes!("../../../../models/clipgrasp-tiny/model.safetensors"),
    ),
    (
        "preprocessor_config.json",
        include_bytes!("../../../../models/clipgrasp-tiny/preprocessor_config.json"),
    ),
    (
        "training_words.json",
        include_bytes!("../../../../models/clipgrasp-tiny/training_words.json"),
    ),
];
