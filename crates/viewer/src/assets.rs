//! The page, embedded in the binary: only these names are served.

/// `(path, content type, bytes)` of every embedded file.
pub const ASSETS: &[(&str, &str, &str)] = &[
    (
        "/",
        "text/html; charset=utf-8",
        include_str!("../assets/index.html"),
    ),
    (
        "/assets/viewer.js",
        "text/javascript; charset=utf-8",
        include_str!("../assets/viewer.js"),
    ),
    (
        "/assets/viewer.css",
        "text/css; charset=utf-8",
        include_str!("../assets/viewer.css"),
    ),
];

/// The embedded file at `path`.
pub fn asset(path: &str) -> Option<(&'static str, &'static str)> {
    let path = if path == "/index.html" { "/" } else { path };
    ASSETS
        .iter()
        .find(|(p, _, _)| *p == path)
        .map(|(_, t, b)| (*t, *b))
}
