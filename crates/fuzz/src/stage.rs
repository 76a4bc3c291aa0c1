//! A target's *first check*: the stage at which its parser decides whether the files are its
//! format at all (the files are found and read as text where they are text; JSON syntax;
//! safetensors framing and header; an image's signature and header). An input that passes it
//! reaches the parser's later stages (schema, values, consistency between files), which is
//! where a mutation fuzzer without coverage feedback has to get to find anything; the runner
//! counts the mutated inputs that did ([`crate::Stats::past_first`]).
//!
//! A rejection is recognised from the target's error message (the runner's only view of the
//! outcome): the messages the first check's libraries and the parsers' read errors produce.
//! The lists are the Display texts of `serde_json` 1.0 and `safetensors` 0.8; the fuzz test
//! `first_check_is_recognised` breaks each target's files both ways (syntax broken: must be a
//! first-check rejection; well-formed but empty: must not be), so a message that changes
//! shows up there.

use std::io::Cursor;

use crate::input::Input;

/// A format whose syntax or framing the first check covers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// JSON syntax (`serde_json`'s syntax errors, not its type or value errors).
    Json,
    /// Safetensors framing: header length, header JSON and its tensor entries, offsets
    /// covering the data (`safetensors`' own errors, not the parser's checks of names, shapes
    /// and dtypes).
    Safetensors,
    /// The image file the target reads (`image.png`, else `image.jpg`) has a header that
    /// decodes (PNG signature and chunks up to the image data, JPEG markers up to the frame
    /// header); judged on the input itself, as the decoder reports both stages alike.
    ImageHeader,
}

/// What a target checks first, and how its rejections are recognised.
#[derive(Clone, Copy, Debug)]
pub struct FirstCheck {
    /// Files read by the check: an I/O or text-encoding error naming one of them is a
    /// first-check rejection.
    pub files: &'static [&'static str],
    /// Formats whose syntax or framing the check covers.
    pub formats: &'static [Format],
    /// Further messages of the check, in the parser's words (no such folder, no such model).
    pub messages: &'static [&'static str],
}

/// Read errors: a file missing or unreadable, or text that is not UTF-8.
const IO: &[&str] = &[
    "cannot read",
    "No such file or directory",
    "os error",
    "did not contain valid UTF-8",
    "is not UTF-8",
];

/// `serde_json`'s syntax errors (`ErrorCode`'s Display, serde_json 1.0).
const JSON_SYNTAX: &[&str] = &[
    "EOF while parsing",
    "expected `:`",
    "expected `,` or `]`",
    "expected `,` or `}`",
    "expected ident",
    "expected value",
    "expected `\"`",
    "invalid escape",
    "invalid number",
    "number out of range",
    "invalid unicode code point",
    "control character (\\u0000-\\u001F) found while parsing a string",
    "key must be a string",
    "expected key to be a number in quotes",
    "float key must be finite",
    "lone leading surrogate in hex escape",
    "trailing comma",
    "trailing characters",
    "unexpected end of hex escape",
    "recursion limit exceeded",
];

/// `safetensors`' errors about the file's framing (`SafeTensorError`'s Display, 0.8).
const SAFETENSORS: &[&str] = &[
    "invalid UTF-8 in header",
    "invalid JSON in header",
    "header too large",
    "header too small",
    "invalid header length",
    "invalid shape, data type, or offset for tensor",
    "invalid offset for tensor",
    "incomplete metadata, file not fully covered",
    "overflow computing buffer size",
    "I/O error",
];

fn any(message: &str, markers: &[&str]) -> bool {
    markers.iter().any(|m| message.contains(m))
}

/// The image the `image` target reads, and whether its header decodes (the format from the
/// name, as `image::open` takes it).
fn image_header_decodes(input: &Input) -> bool {
    let Some(f) = ["image.png", "image.jpg"]
        .iter()
        .find_map(|n| input.file(n))
    else {
        return false;
    };
    let Ok(format) = image::ImageFormat::from_path(&f.name) else {
        return false;
    };
    image::ImageReader::with_format(Cursor::new(&f.bytes), format)
        .into_dimensions()
        .is_ok()
}

impl FirstCheck {
    /// Whether the target's error `message` on `input` (the work folder's path removed) is a
    /// rejection by this check.
    pub fn rejects(&self, input: &Input, message: &str) -> bool {
        let io = any(message, IO) && self.files.iter().any(|f| message.contains(f));
        io || any(message, self.messages)
            || self.formats.iter().any(|f| match f {
                Format::Json => any(message, JSON_SYNTAX),
                Format::Safetensors => any(message, SAFETENSORS),
                Format::ImageHeader => !image_header_decodes(input),
            })
    }

    /// Whether an outcome got past the check: `Ok`, or an error of a later stage.
    pub fn passed(&self, input: &Input, result: &Result<(), String>) -> bool {
        match result {
            Ok(()) => true,
            Err(e) => !self.rejects(input, e),
        }
    }

    /// The check in words (`fuzz --list`).
    pub fn describe(&self) -> String {
        let mut parts = vec![format!("{} read", self.files.join(", "))];
        for f in self.formats {
            parts.push(
                match f {
                    Format::Json => "JSON syntax",
                    Format::Safetensors => "safetensors framing",
                    Format::ImageHeader => "image header",
                }
                .into(),
            );
        }
        parts.join("; ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const JSON: FirstCheck = FirstCheck {
        files: &["a.json"],
        formats: &[Format::Json],
        messages: &[],
    };

    #[test]
    fn syntax_and_read_errors_are_the_first_check_and_type_errors_are_not() {
        let i = Input::default();
        assert!(JSON.rejects(&i, "/a.json: EOF while parsing a value at line 1 column 0"));
        assert!(JSON.rejects(
            &i,
            "/a.json: cannot read: No such file or directory (os error 2)"
        ));
        assert!(!JSON.rejects(&i, "/a.json: invalid type: null, expected f32 at line 3"));
        // A read error of another file is a later stage (the images of a transforms file).
        assert!(!JSON.rejects(&i, "/b.png: cannot read: unexpected end of file"));
        assert!(JSON.passed(&i, &Ok(())));
    }

    #[test]
    fn an_image_passes_when_its_header_decodes() {
        let check = FirstCheck {
            files: &["image.png"],
            formats: &[Format::ImageHeader],
            messages: &[],
        };
        let mut png = Vec::new();
        image::DynamicImage::new_rgb8(2, 2)
            .write_to(&mut Cursor::new(&mut png), image::ImageFormat::Png)
            .expect("encode a png");
        let whole = Input::single("image.png", png.clone());
        assert!(!check.rejects(&whole, "Format error decoding Png: Corrupt deflate stream"));
        let cut = Input::single("image.png", png[..12].to_vec());
        assert!(check.rejects(&cut, "Format error decoding Png: unexpected end"));
    }
}
