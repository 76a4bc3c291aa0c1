//! The deterministic mutator: byte-level mutations for any file, structure-aware ones by
//! [`Kind`] (JSON values, text fields, safetensors headers, PNG chunks), and splicing between
//! corpus entries.

use serde_json::{Map, Value};

use crate::input::{FileInput, Input, Kind};
use crate::rng::Rng;

/// Numbers that break parsers, as JSON/text tokens: zero and signs, the edges of the integer
/// types, huge and tiny floats, values that overflow `f32` but not `f64`, and non-JSON tokens
/// (`NaN`, `Infinity`) that only a lenient reader accepts.
const NUMBERS: &[&str] = &[
    "0",
    "-0",
    "0.0",
    "-0.0",
    "1",
    "-1",
    "2",
    "3",
    "7",
    "255",
    "256",
    "65535",
    "65536",
    "-2147483648",
    "2147483647",
    "4294967295",
    "4294967296",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551615",
    "18446744073709551616",
    "1e-45",
    "1e-320",
    "1e-9",
    "0.5",
    "3.4028236e38",
    "1e39",
    "-1e39",
    "1e300",
    "-1e300",
    "1.7976931348623157e308",
    "1e999",
    "NaN",
    "-NaN",
    "nan",
    "inf",
    "-inf",
    "Infinity",
    "-Infinity",
    "1e",
    "-",
    "0x10",
];

/// Strings that break parsers: empty, blank, numeric-looking (metadata values are numbers in
/// strings), path-like, and odd Unicode.
const STRINGS: &[&str] = &[
    "",
    " ",
    "\t\n",
    "0",
    "-1",
    "1e30",
    "nan",
    "inf",
    "-inf",
    "NaN",
    "0 0",
    "0 0 0",
    "nan nan nan",
    "1e39 0 0",
    "0 0 0 0",
    "window",
    "dense",
    "oracle",
    "world",
    "lerf",
    "product",
    "panda_link0",
    "opengl",
    "PINHOLE",
    "OPENCV",
    "clipgrasp-rgb-v1",
    "clipgrasp-features-v1",
    "F32",
    "F16",
    "U32",
    "I64",
    "BOOL",
    ".",
    "..",
    "/",
    "../../x",
    "a/b/../../..",
    "r_0",
    "\u{0}",
    "é",
    "\u{202e}abc",
    "日本語",
    "🦀",
    "\u{FFFD}",
    "<|startoftext|>",
    "<|endoftext|>",
    "a mug",
    "the handle of the mug",
];

/// Little-endian integers worth writing into binary data.
const INTS: &[u64] = &[
    0,
    1,
    2,
    0x7F,
    0x80,
    0xFF,
    0x100,
    0x7FFF,
    0x8000,
    0xFFFF,
    0x7FFF_FFFF,
    0x8000_0000,
    0xFFFF_FFFF,
    0x1_0000_0000,
    0x7FFF_FFFF_FFFF_FFFF,
    0x8000_0000_0000_0000,
    u64::MAX,
];

/// Bit patterns of special floats (f32 and f64): NaN, infinities, -0, the largest, subnormal.
const FLOAT_BITS_F32: &[u32] = &[
    0x7FC0_0000,
    0x7F80_0000,
    0xFF80_0000,
    0x8000_0000,
    0x7F7F_FFFF,
    0x0000_0001,
];
const FLOAT_BITS_F64: &[u64] = &[
    0x7FF8_0000_0000_0000,
    0x7FF0_0000_0000_0000,
    0xFFF0_0000_0000_0000,
    0x8000_0000_0000_0000,
    0x7FEF_FFFF_FFFF_FFFF,
    0x0000_0000_0000_0001,
];

/// The mutator: a seeded generator plus the largest file it may produce.
#[derive(Clone, Debug)]
pub struct Mutator {
    /// Its random stream.
    pub rng: Rng,
    /// Files are cut to this many bytes (keeps repeated growth from running out of memory).
    pub max_file: usize,
}

impl Mutator {
    /// A mutator for `seed` whose files stay under `max_file` bytes.
    pub fn new(seed: u64, max_file: usize) -> Self {
        Self {
            rng: Rng::new(seed),
            max_file,
        }
    }

    /// A mutated copy of `base`: one to four mutations of its files, sometimes a whole file
    /// replaced by the same file of another corpus entry, removed, or emptied.
    pub fn mutate(&mut self, base: &Input, corpus: &[Input]) -> Input {
        let mut out = base.clone();
        if out.files.is_empty() {
            return out;
        }
        let rounds = 1 + self.rng.below(4) * usize::from(self.rng.one_in(2));
        for _ in 0..rounds {
            let i = self.rng.below(out.files.len());
            match self.rng.below(40) {
                // Take the file from another entry (cross-over between bundles).
                0 | 1 => {
                    let other = self.rng.pick(corpus);
                    if let Some(f) = other.file(&out.files[i].name) {
                        out.files[i].bytes = f.bytes.clone();
                    }
                }
                // A missing file.
                2 if out.files.len() > 1 => {
                    out.files.remove(i);
                    continue;
                }
                // An empty file.
                3 => out.files[i].bytes.clear(),
                _ => {
                    let donor = self.donor(corpus, &out.files[i]);
                    let f = &mut out.files[i];
                    let mut bytes = std::mem::take(&mut f.bytes);
                    self.mutate_file(f.kind, &mut bytes, donor.as_deref());
                    f.bytes = bytes;
                }
            }
            let last = out.files.len() - 1;
            out.files[i.min(last)].bytes.truncate(self.max_file);
        }
        out
    }

    /// Bytes of a random file of a random corpus entry, preferring one of the same kind.
    fn donor(&mut self, corpus: &[Input], like: &FileInput) -> Option<Vec<u8>> {
        let entry = self.rng.pick(corpus);
        let same: Vec<&FileInput> = entry.files.iter().filter(|f| f.kind == like.kind).collect();
        if !same.is_empty() {
            return Some(self.rng.pick(&same).bytes.clone());
        }
        entry.files.first().map(|f| f.bytes.clone())
    }

    /// Mutates one file's bytes in place according to its kind.
    pub fn mutate_file(&mut self, kind: Kind, bytes: &mut Vec<u8>, donor: Option<&[u8]>) {
        // A fifth of the time, plain bytes whatever the kind: parsers must survive those too.
        if self.rng.one_in(5) {
            return self.mutate_bytes(bytes, donor);
        }
        match kind {
            Kind::Json => {
                if !self.mutate_json(bytes, donor) {
                    self.mutate_bytes(bytes, donor);
                }
            }
            Kind::Text => self.mutate_text(bytes, donor),
            Kind::Safetensors => self.mutate_safetensors(bytes, donor),
            Kind::Png => {
                if !self.mutate_png(bytes) {
                    self.mutate_bytes(bytes, donor);
                }
            }
            Kind::Bytes => self.mutate_binary(bytes, donor),
        }
    }

    // Bytes -------------------------------------------------------------------------------

    /// One byte-level mutation: bit flip, random or special byte, insert, delete, duplicate,
    /// truncate, or a splice from `donor`.
    pub fn mutate_bytes(&mut self, b: &mut Vec<u8>, donor: Option<&[u8]>) {
        let n = b.len();
        match self.rng.below(11) {
            0 if n > 0 => {
                let i = self.rng.below(n);
                b[i] ^= 1 << self.rng.below(8);
            }
            1 if n > 0 => {
                let i = self.rng.below(n);
                b[i] = self.rng.next_u64() as u8;
            }
            2 if n > 0 => {
                let i = self.rng.below(n);
                b[i] = *self
                    .rng
                    .pick(&[0u8, 0xFF, 0x7F, 0x80, b'0', b'9', b'-', b'"', b'{']);
            }
            3 => {
                let at = self.rng.below(n + 1);
                let len = self.rng.small_len(32);
                let ins: Vec<u8> = (0..len).map(|_| self.rng.next_u64() as u8).collect();
                b.splice(at..at, ins);
            }
            4 if n > 0 => {
                let at = self.rng.below(n);
                let len = self.rng.small_len(n - at);
                b.drain(at..at + len);
            }
            5 if n > 0 => {
                let at = self.rng.below(n);
                let len = self.rng.small_len(n - at);
                let copy = b[at..at + len].to_vec();
                let to = self.rng.below(n + 1);
                b.splice(to..to, copy);
            }
            6 => b.truncate(self.rng.below(n + 1)),
            7 => {
                if let Some(d) = donor.filter(|d| !d.is_empty()) {
                    // Splice: our head, the donor's tail.
                    let cut = self.rng.below(n + 1);
                    let from = self.rng.below(d.len());
                    b.truncate(cut);
                    b.extend_from_slice(&d[from..]);
                }
            }
            8 if n > 0 => {
                let at = self.rng.below(n);
                let v = *self.rng.pick(INTS);
                let width = *self.rng.pick(&[1usize, 2, 4, 8]);
                for (k, byte) in v.to_le_bytes().iter().take(width).enumerate() {
                    if let Some(x) = b.get_mut(at + k) {
                        *x = *byte;
                    }
                }
            }
            9 if n > 0 => {
                // Overwrite a range with a piece of the donor (or of itself).
                let src = donor.filter(|d| !d.is_empty()).unwrap_or(&b[..]).to_vec();
                let from = self.rng.below(src.len());
                let len = self.rng.small_len(src.len() - from);
                let at = self.rng.below(n);
                for k in 0..len {
                    if let Some(x) = b.get_mut(at + k) {
                        *x = src[from + k];
                    }
                }
            }
            _ => {
                let at = self.rng.below(n + 1);
                let s = self.rng.pick(NUMBERS).as_bytes().to_vec();
                b.splice(at..at, s);
            }
        }
    }

    /// Binary records (COLMAP `.bin`, JPEG): special integers and floats at aligned offsets
    /// as often as plain byte mutations.
    fn mutate_binary(&mut self, b: &mut Vec<u8>, donor: Option<&[u8]>) {
        if b.len() < 8 || self.rng.one_in(2) {
            return self.mutate_bytes(b, donor);
        }
        let at = self.rng.below(b.len() / 4) * 4;
        let bytes: Vec<u8> = match self.rng.below(3) {
            0 => (*self.rng.pick(INTS)).to_le_bytes().to_vec(),
            1 => (*self.rng.pick(FLOAT_BITS_F32)).to_le_bytes().to_vec(),
            _ => (*self.rng.pick(FLOAT_BITS_F64)).to_le_bytes().to_vec(),
        };
        let width = if self.rng.one_in(2) { 4 } else { bytes.len() };
        for (k, v) in bytes.iter().take(width).enumerate() {
            if let Some(x) = b.get_mut(at + k) {
                *x = *v;
            }
        }
    }

    // Text --------------------------------------------------------------------------------

    /// Whitespace-separated text: a field replaced by a special number or string, a field or
    /// line removed, repeated or swapped, or a line taken from `donor`.
    fn mutate_text(&mut self, b: &mut Vec<u8>, donor: Option<&[u8]>) {
        let Ok(text) = std::str::from_utf8(b) else {
            return self.mutate_bytes(b, donor);
        };
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        if lines.is_empty() {
            return self.mutate_bytes(b, donor);
        }
        let li = self.rng.below(lines.len());
        match self.rng.below(8) {
            0..=2 => {
                let mut fields: Vec<String> = lines[li].split(' ').map(str::to_string).collect();
                let fi = self.rng.below(fields.len());
                fields[fi] = if self.rng.one_in(4) {
                    self.rng.pick(STRINGS).to_string()
                } else {
                    self.rng.pick(NUMBERS).to_string()
                };
                lines[li] = fields.join(" ");
            }
            3 => {
                let mut fields: Vec<&str> = lines[li].split(' ').collect();
                match self.rng.below(3) {
                    0 if !fields.is_empty() => {
                        fields.remove(self.rng.below(fields.len()));
                    }
                    1 if !fields.is_empty() => {
                        let f = fields[self.rng.below(fields.len())];
                        fields.insert(self.rng.below(fields.len() + 1), f);
                    }
                    _ => fields.push("0"),
                }
                lines[li] = fields.join(" ");
            }
            4 => {
                lines.remove(li);
            }
            5 => {
                let l = lines[li].clone();
                let times = if self.rng.one_in(8) { 64 } else { 1 };
                for _ in 0..times {
                    lines.insert(li, l.clone());
                }
            }
            6 => {
                let lj = self.rng.below(lines.len());
                lines.swap(li, lj);
            }
            _ => {
                let from = donor
                    .and_then(|d| std::str::from_utf8(d).ok())
                    .map(|d| d.lines().map(str::to_string).collect::<Vec<_>>())
                    .filter(|d| !d.is_empty());
                match from {
                    Some(d) => {
                        let l = self.rng.pick(&d).clone();
                        lines.insert(li, l);
                    }
                    None => lines.insert(li, "#".into()),
                }
            }
        }
        let mut s = lines.join("\n");
        if !self.rng.one_in(8) {
            s.push('\n');
        }
        *b = s.into_bytes();
    }

    // JSON --------------------------------------------------------------------------------

    /// A structure-aware JSON mutation; false when `b` is not JSON (the caller falls back to
    /// bytes).
    pub fn mutate_json(&mut self, b: &mut Vec<u8>, donor: Option<&[u8]>) -> bool {
        let Ok(mut v) = serde_json::from_slice::<Value>(b) else {
            return false;
        };
        let donor_v = donor.and_then(|d| serde_json::from_slice::<Value>(d).ok());
        // Raw tokens (NaN, 1e999, ...) cannot live in a `Value`: a placeholder string is put
        // in the tree and replaced in the text.
        let mut raw: Option<String> = None;
        let paths = paths_of(&v);
        let path = self.rng.pick(&paths).clone();
        let choice = self.rng.below(14);
        if choice == 11 {
            // Swap with another node of the same document.
            let other = self.rng.pick(&paths).clone();
            let mut copy = v.clone();
            let x = node_at(&mut copy, &path).clone();
            let y = node_at(&mut copy, &other).take();
            *node_at(&mut v, &path) = y;
            *node_at(&mut v, &other) = x;
            return self.finish_json(b, &v, None);
        }
        let node = node_at(&mut v, &path);
        match choice {
            0..=2 if node.is_string() && !self.rng.one_in(3) => {
                // A string (metadata values are numbers in strings): a special number or a
                // list of them, as text.
                let n = if self.rng.one_in(3) {
                    self.rng.range(1, 4)
                } else {
                    1
                };
                let toks: Vec<&str> = (0..n).map(|_| *self.rng.pick(NUMBERS)).collect();
                *node = Value::String(toks.join(" "));
            }
            0..=2 => {
                // A number (or anything) replaced by a special number (half the time one of
                // the few that break sizes and indices most).
                let tok = if self.rng.one_in(2) {
                    *self.rng.pick(&["0", "1", "-1", "2", "1e30"])
                } else {
                    *self.rng.pick(NUMBERS)
                };
                match serde_json::from_str::<Value>(tok) {
                    Ok(n) if !self.rng.one_in(4) => *node = n,
                    _ => {
                        *node = Value::String(PLACEHOLDER.into());
                        raw = Some(tok.to_string());
                    }
                }
            }
            3 => {
                // Another type.
                *node = match self.rng.below(7) {
                    0 => Value::Null,
                    1 => Value::Bool(self.rng.one_in(2)),
                    2 => Value::String(self.rng.pick(STRINGS).to_string()),
                    3 => Value::Array(vec![]),
                    4 => Value::Object(Map::new()),
                    5 => Value::Array(vec![node.take()]),
                    _ => Value::from(self.rng.below(5) as i64 - 1),
                };
            }
            4 => {
                // Drop a key (or an element).
                match node {
                    Value::Object(m) if !m.is_empty() => {
                        let k = self.pick_key(m);
                        m.remove(&k);
                    }
                    Value::Array(a) if !a.is_empty() => {
                        a.remove(self.rng.below(a.len()));
                    }
                    other => *other = Value::Null,
                }
            }
            5 => {
                // Deep nesting (past serde_json's recursion limit of 128 sometimes).
                let depth = *self.rng.pick(&[2usize, 8, 64, 127, 129, 300, 5000]);
                if depth > 200 {
                    *node = Value::String(PLACEHOLDER.into());
                    let open = if self.rng.one_in(2) { "[" } else { "{\"a\":" };
                    let close = if open == "[" { "]" } else { "}" };
                    raw = Some(format!("{}0{}", open.repeat(depth), close.repeat(depth)));
                } else {
                    let mut x = node.take();
                    for _ in 0..depth {
                        x = if self.rng.one_in(2) {
                            Value::Array(vec![x])
                        } else {
                            let mut m = Map::new();
                            m.insert("a".into(), x);
                            Value::Object(m)
                        };
                    }
                    *node = x;
                }
            }
            6 => {
                // A long or odd string.
                *node = Value::String(match self.rng.below(3) {
                    0 => "a".repeat(*self.rng.pick(&[256usize, 4096, 65536])),
                    1 => self.rng.pick(STRINGS).repeat(self.rng.range(1, 300)),
                    _ => self.rng.pick(STRINGS).to_string(),
                });
            }
            7 => {
                // Arrays: emptied, an element repeated, many copies.
                match node {
                    Value::Array(a) if !a.is_empty() => match self.rng.below(3) {
                        0 => a.clear(),
                        1 => {
                            let e = a[self.rng.below(a.len())].clone();
                            a.insert(self.rng.below(a.len() + 1), e);
                        }
                        _ => {
                            let e = a[self.rng.below(a.len())].clone();
                            let times = *self.rng.pick(&[10usize, 100, 1000]);
                            a.extend(std::iter::repeat_n(e, times));
                        }
                    },
                    other => *other = Value::Array(vec![other.take(), Value::Null]),
                }
            }
            8 => {
                // A new key: one seen elsewhere, with a special value.
                let keys = donor_v.as_ref().map(keys_of).unwrap_or_default();
                if let Value::Object(m) = node {
                    let k = if keys.is_empty() {
                        self.rng.pick(STRINGS).to_string()
                    } else {
                        self.rng.pick(&keys).clone()
                    };
                    let val = match self.rng.below(3) {
                        0 => Value::Null,
                        1 => {
                            let tok = self.rng.pick::<&str>(NUMBERS);
                            serde_json::from_str(tok).unwrap_or(Value::Null)
                        }
                        _ => Value::String(self.rng.pick(STRINGS).to_string()),
                    };
                    m.insert(k, val);
                } else {
                    *node = Value::Object(Map::new());
                }
            }
            9 => {
                // A subtree of the donor spliced in.
                if let Some(d) = &donor_v {
                    let dp = paths_of(d);
                    let p = self.rng.pick(&dp).clone();
                    let mut d = d.clone();
                    *node = node_at(&mut d, &p).take();
                }
            }
            10 => {
                // Numbers nudged: sign flipped, scaled, off by one.
                if let Some(x) = node.as_f64() {
                    let y = match self.rng.below(5) {
                        0 => -x,
                        1 => x * 1e6,
                        2 => x + 1.0,
                        3 => x - 1.0,
                        _ => x * 1e-6,
                    };
                    *node = if y.fract() == 0.0 && y.abs() < 9e15 {
                        Value::from(y as i64)
                    } else {
                        serde_json::Number::from_f64(y).map_or(Value::Null, Value::Number)
                    };
                } else if let Value::String(s) = node {
                    // Strings: truncated, doubled, or a character changed.
                    let chars: Vec<char> = s.chars().collect();
                    *s = match self.rng.below(3) {
                        0 => chars[..self.rng.below(chars.len() + 1)].iter().collect(),
                        1 => s.repeat(2),
                        _ => {
                            let mut c = chars;
                            if !c.is_empty() {
                                let i = self.rng.below(c.len());
                                c[i] = *self.rng.pick(&['0', ' ', '.', '/', '-', 'e', 'é']);
                            }
                            c.into_iter().collect()
                        }
                    };
                }
            }
            12 => {
                // Object keys renamed (a typo of a real key).
                if let Value::Object(m) = node {
                    if !m.is_empty() {
                        let k = self.pick_key(m);
                        if let Some(val) = m.remove(&k) {
                            m.insert(format!("{k}_"), val);
                        }
                    }
                } else {
                    *node = Value::Bool(true);
                }
            }
            _ => {
                // Integer edge cases for sizes, counts and indices.
                let v = *self.rng.pick(INTS);
                *node = Value::from(v);
            }
        }
        self.finish_json(b, &v, raw)
    }

    /// Writes `v` (compact or pretty) into `b`, with the raw token in place of the
    /// placeholder.
    fn finish_json(&mut self, b: &mut Vec<u8>, v: &Value, raw: Option<String>) -> bool {
        let mut text = if self.rng.one_in(2) {
            serde_json::to_string(v).unwrap_or_default()
        } else {
            serde_json::to_string_pretty(v).unwrap_or_default()
        };
        if let Some(r) = raw {
            text = text.replacen(&format!("\"{PLACEHOLDER}\""), &r, 1);
        }
        *b = text.into_bytes();
        true
    }

    fn pick_key(&mut self, m: &Map<String, Value>) -> String {
        let keys: Vec<&String> = m.keys().collect();
        (*self.rng.pick(&keys)).clone()
    }

    // Safetensors ---------------------------------------------------------------------------

    /// Safetensors: the JSON header mutated and re-framed (most often), a mutation that keeps
    /// the header a valid safetensors header (so that the parser's own checks of metadata,
    /// names, dtypes and shapes are reached), the length prefix replaced, the data cut or
    /// filled with special floats, or plain bytes.
    fn mutate_safetensors(&mut self, b: &mut Vec<u8>, donor: Option<&[u8]>) {
        let Some((header, data)) = split_safetensors(b) else {
            return self.mutate_bytes(b, donor);
        };
        let (mut header, mut data) = (header.to_vec(), data.to_vec());
        let donor_header = donor.and_then(split_safetensors).map(|(h, _)| h.to_vec());
        let mut prefix: Option<u64> = None;
        match self.rng.below(11) {
            8..=10 => {
                if let Some((h, d)) = self.mutate_safetensors_entry(&header, &data) {
                    (header, data) = (h, d);
                }
            }
            0..=4 => {
                if !self.mutate_json(&mut header, donor_header.as_deref()) {
                    self.mutate_bytes(&mut header, None);
                } else if !self.rng.one_in(3) {
                    // Most of the time the framing is repaired, so that the header's shapes
                    // and dtypes (not the offsets) are what the loader sees.
                    if let Some((h, d)) = reframe(&header, &data, self.max_file) {
                        (header, data) = (h, d);
                    }
                }
            }
            5 => prefix = Some(*self.rng.pick(INTS)),
            6 => {
                let n = data.len();
                match self.rng.below(3) {
                    0 => data.truncate(self.rng.below(n + 1)),
                    1 => data.extend(std::iter::repeat_n(0u8, self.rng.small_len(64))),
                    _ if n >= 4 => {
                        let at = self.rng.below(n / 4) * 4;
                        let bits = *self.rng.pick(FLOAT_BITS_F32);
                        data[at..at + 4].copy_from_slice(&bits.to_le_bytes());
                    }
                    _ => {}
                }
            }
            _ => self.mutate_bytes(&mut header, None),
        }
        let len = prefix.unwrap_or(header.len() as u64);
        let mut out = len.to_le_bytes().to_vec();
        out.extend_from_slice(&header);
        out.extend_from_slice(&data);
        *b = out;
    }

    /// One change that keeps a safetensors header valid: a `__metadata__` value replaced by a
    /// special string or number, removed or added, or a tensor's dtype or one of its
    /// dimensions replaced (then re-framed). `None` when the header is not an object.
    fn mutate_safetensors_entry(
        &mut self,
        header: &[u8],
        data: &[u8],
    ) -> Option<(Vec<u8>, Vec<u8>)> {
        let mut v: Value = serde_json::from_slice(header).ok()?;
        let m = v.as_object_mut()?;
        let tensors: Vec<String> = m.keys().filter(|k| *k != "__metadata__").cloned().collect();
        if tensors.is_empty() || self.rng.one_in(2) {
            let meta = m
                .entry("__metadata__")
                .or_insert_with(|| Value::Object(Map::new()))
                .as_object_mut()?;
            let keys: Vec<String> = meta.keys().cloned().collect();
            match self.rng.below(6) {
                0 if !keys.is_empty() => {
                    meta.remove(self.rng.pick(&keys));
                }
                1 => {
                    let k = self.rng.pick(STRINGS).to_string();
                    meta.insert(k, Value::String(self.rng.pick(NUMBERS).to_string()));
                }
                _ if !keys.is_empty() => {
                    let k = self.rng.pick(&keys).clone();
                    let value = if self.rng.one_in(2) {
                        self.rng.pick(NUMBERS).to_string()
                    } else {
                        self.rng.pick(STRINGS).to_string()
                    };
                    meta.insert(k, Value::String(value));
                }
                _ => {}
            }
            let header = serde_json::to_vec(&v).ok()?;
            return Some((header, data.to_vec()));
        }
        let name = self.rng.pick(&tensors).clone();
        let t = m.get_mut(&name)?.as_object_mut()?;
        if self.rng.one_in(3) {
            let d = *self
                .rng
                .pick(&["F32", "F16", "BF16", "F64", "U8", "I32", "I64", "BOOL"]);
            t.insert("dtype".into(), Value::String(d.into()));
        } else {
            let shape = t.get_mut("shape")?.as_array_mut()?;
            let dim = *self.rng.pick(&[0u64, 1, 2, 3, 4, 7, 16, 255]);
            match self.rng.below(4) {
                0 => shape.push(dim.into()),
                1 if !shape.is_empty() => {
                    shape.remove(self.rng.below(shape.len()));
                }
                _ if !shape.is_empty() => {
                    let i = self.rng.below(shape.len());
                    shape[i] = dim.into();
                }
                _ => shape.push(dim.into()),
            }
        }
        reframe(&serde_json::to_vec(&v).ok()?, data, self.max_file)
    }

    // PNG ---------------------------------------------------------------------------------

    /// PNG: a chunk's data mutated and its CRC recomputed, IHDR fields replaced, a chunk
    /// removed or repeated; false when `b` is not a PNG.
    fn mutate_png(&mut self, b: &mut Vec<u8>) -> bool {
        let Some(mut chunks) = png_chunks(b) else {
            return false;
        };
        if chunks.is_empty() {
            return false;
        }
        let i = self.rng.below(chunks.len());
        match self.rng.below(6) {
            0 | 1 => {
                let (_, data) = &mut chunks[i];
                self.mutate_bytes(data, None);
            }
            2 => {
                if let Some((_, ihdr)) = chunks.iter_mut().find(|c| &c.0 == b"IHDR") {
                    if ihdr.len() >= 13 {
                        match self.rng.below(4) {
                            0 | 1 => {
                                let at = if self.rng.one_in(2) { 0 } else { 4 };
                                let v = *self.rng.pick(&[
                                    0u32,
                                    1,
                                    2,
                                    3,
                                    7,
                                    8,
                                    9,
                                    255,
                                    4096,
                                    65535,
                                    100_000,
                                    0x7FFF_FFFF,
                                    0xFFFF_FFFF,
                                ]);
                                ihdr[at..at + 4].copy_from_slice(&v.to_be_bytes());
                            }
                            2 => ihdr[8] = *self.rng.pick(&[0u8, 1, 2, 4, 8, 16, 32]),
                            _ => ihdr[9] = *self.rng.pick(&[0u8, 1, 2, 3, 4, 5, 6, 7]),
                        }
                    }
                }
            }
            3 if chunks.len() > 1 => {
                chunks.remove(i);
            }
            4 => {
                let c = chunks[i].clone();
                chunks.insert(i, c);
            }
            _ => {
                let (_, data) = &mut chunks[i];
                data.truncate(self.rng.below(data.len() + 1));
            }
        }
        *b = png_bytes(&chunks);
        true
    }
}

const PLACEHOLDER: &str = "@@clipgrasp-fuzz-raw@@";

/// A step into a JSON value: an object key or an array index.
#[derive(Clone, Debug)]
enum Step {
    Key(String),
    Index(usize),
}

/// Every node's path (the root included), capped at a few thousand.
fn paths_of(v: &Value) -> Vec<Vec<Step>> {
    let mut out = Vec::new();
    let mut stack: Vec<(Vec<Step>, &Value)> = vec![(Vec::new(), v)];
    while let Some((p, v)) = stack.pop() {
        if out.len() >= 4096 {
            break;
        }
        match v {
            Value::Object(m) => {
                for (k, c) in m {
                    let mut q = p.clone();
                    q.push(Step::Key(k.clone()));
                    stack.push((q, c));
                }
            }
            Value::Array(a) => {
                // Long arrays: a sample of their elements.
                for (i, c) in a.iter().enumerate().take(64) {
                    let mut q = p.clone();
                    q.push(Step::Index(i));
                    stack.push((q, c));
                }
            }
            _ => {}
        }
        out.push(p);
    }
    out
}

/// The node at `path` (the deepest existing one when the path no longer fits).
fn node_at<'a>(v: &'a mut Value, path: &[Step]) -> &'a mut Value {
    let mut cur = v;
    for s in path {
        let fits = match (s, &*cur) {
            (Step::Key(k), Value::Object(m)) => m.contains_key(k),
            (Step::Index(i), Value::Array(a)) => *i < a.len(),
            _ => false,
        };
        if !fits {
            break;
        }
        // Both exist (checked above): indexing neither inserts nor panics.
        cur = match s {
            Step::Key(k) => &mut cur[k.as_str()],
            Step::Index(i) => &mut cur[*i],
        };
    }
    cur
}

/// Every object key of a document.
fn keys_of(v: &Value) -> Vec<String> {
    let mut out = Vec::new();
    let mut stack = vec![v];
    while let Some(v) = stack.pop() {
        match v {
            Value::Object(m) => {
                for (k, c) in m {
                    out.push(k.clone());
                    stack.push(c);
                }
            }
            Value::Array(a) => stack.extend(a.iter().take(16)),
            _ => {}
        }
    }
    out
}

/// Bytes per element of a safetensors dtype name.
fn dtype_size(d: &str) -> Option<usize> {
    Some(match d {
        "BOOL" | "U8" | "I8" | "F8_E5M2" | "F8_E4M3" => 1,
        "U16" | "I16" | "F16" | "BF16" => 2,
        "U32" | "I32" | "F32" => 4,
        "U64" | "I64" | "F64" => 8,
        _ => return None,
    })
}

/// A safetensors header whose `data_offsets` are recomputed from each tensor's dtype and
/// shape (tensors in their old order, contiguous from 0), with the data cut or zero-padded to
/// match: the loader then checks the shapes themselves, not the framing. `None` when the
/// header is not an object of tensors or the data would exceed `max`.
fn reframe(header: &[u8], data: &[u8], max: usize) -> Option<(Vec<u8>, Vec<u8>)> {
    let mut v: Value = serde_json::from_slice(header).ok()?;
    let m = v.as_object_mut()?;
    let mut tensors: Vec<(u64, String, usize)> = Vec::new();
    for (k, t) in m.iter() {
        if k == "__metadata__" {
            continue;
        }
        let dtype = dtype_size(t.get("dtype")?.as_str()?)?;
        let mut n: usize = dtype;
        for d in t.get("shape")?.as_array()? {
            n = n.checked_mul(usize::try_from(d.as_u64()?).ok()?)?;
        }
        let begin = t
            .get("data_offsets")
            .and_then(|o| o.get(0))
            .and_then(Value::as_u64)
            .unwrap_or(u64::MAX);
        tensors.push((begin, k.clone(), n));
    }
    tensors.sort();
    let total: usize = tensors.iter().try_fold(0usize, |a, t| a.checked_add(t.2))?;
    if total > max {
        return None;
    }
    let mut out = Vec::with_capacity(total);
    for (begin, name, n) in &tensors {
        let start = out.len();
        let old = usize::try_from(*begin).unwrap_or(usize::MAX);
        let src = data.get(old..).unwrap_or(&[]);
        out.extend_from_slice(&src[..src.len().min(*n)]);
        out.resize(start + n, 0);
        m.get_mut(name)?["data_offsets"] = serde_json::json!([start, start + n]);
    }
    Some((serde_json::to_vec(&v).ok()?, out))
}

/// The header and data of a safetensors file, when its length prefix fits.
fn split_safetensors(b: &[u8]) -> Option<(&[u8], &[u8])> {
    let n = u64::from_le_bytes(b.get(..8)?.try_into().ok()?) as usize;
    let end = 8usize.checked_add(n).filter(|&e| e <= b.len())?;
    Some((&b[8..end], &b[end..]))
}

const PNG_SIGNATURE: &[u8; 8] = b"\x89PNG\r\n\x1a\n";

/// The chunks (type, data) of a PNG, when it is one.
fn png_chunks(b: &[u8]) -> Option<Vec<([u8; 4], Vec<u8>)>> {
    if b.get(..8)? != PNG_SIGNATURE {
        return None;
    }
    let mut at = 8;
    let mut out = Vec::new();
    while at + 12 <= b.len() {
        let len = u32::from_be_bytes(b[at..at + 4].try_into().ok()?) as usize;
        let end = at.checked_add(12)?.checked_add(len)?;
        if end > b.len() {
            return None;
        }
        let ty: [u8; 4] = b[at + 4..at + 8].try_into().ok()?;
        out.push((ty, b[at + 8..at + 8 + len].to_vec()));
        at = end;
    }
    Some(out)
}

/// A PNG of `chunks`, with correct lengths and CRCs.
fn png_bytes(chunks: &[([u8; 4], Vec<u8>)]) -> Vec<u8> {
    let mut out = PNG_SIGNATURE.to_vec();
    for (ty, data) in chunks {
        out.extend((data.len() as u32).to_be_bytes());
        out.extend(ty);
        out.extend(data);
        let mut crc_in = ty.to_vec();
        crc_in.extend(data);
        out.extend(crc32(&crc_in).to_be_bytes());
    }
    out
}

/// CRC-32 (IEEE, as PNG uses), bitwise: PNG seeds are small.
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn crc_matches_the_png_reference_value() {
        // The IEND chunk's CRC is the same in every PNG.
        assert_eq!(crc32(b"IEND"), 0xAE42_6082);
    }

    #[test]
    fn mutations_are_deterministic_and_json_stays_mostly_json() {
        let seed = Input::single(
            "a.json",
            br#"{"a": [1, 2.5, "x"], "b": {"c": null}}"#.to_vec(),
        );
        let corpus = vec![seed.clone()];
        let run = |s| {
            let mut m = Mutator::new(s, 1 << 20);
            (0..200)
                .map(|_| m.mutate(&seed, &corpus))
                .collect::<Vec<_>>()
        };
        let a = run(1);
        assert_eq!(a, run(1));
        assert_ne!(a, run(2));
        let json = a
            .iter()
            .filter(|i| serde_json::from_slice::<Value>(&i.files[0].bytes).is_ok())
            .count();
        assert!(json > 50, "{json} of 200 mutants are JSON");
    }

    #[test]
    fn safetensors_and_png_mutants_keep_their_framing() {
        let header = br#"{"t":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#;
        let mut st = (header.len() as u64).to_le_bytes().to_vec();
        st.extend_from_slice(header);
        st.extend_from_slice(&1.0f32.to_le_bytes());
        let mut m = Mutator::new(3, 1 << 20);
        let mut framed = 0;
        for _ in 0..100 {
            let mut b = st.clone();
            m.mutate_safetensors(&mut b, None);
            framed += usize::from(split_safetensors(&b).is_some());
        }
        assert!(framed > 50, "{framed}");
        // The schema-keeping mutation leaves a file safetensors itself accepts.
        let mut changed = 0;
        for _ in 0..100 {
            let (h, d) = m
                .mutate_safetensors_entry(header, &1.0f32.to_le_bytes())
                .expect("a header of tensors");
            let mut b = (h.len() as u64).to_le_bytes().to_vec();
            b.extend_from_slice(&h);
            b.extend_from_slice(&d);
            safetensors::SafeTensors::deserialize(&b).expect("still a safetensors file");
            changed += usize::from(b != st);
        }
        assert!(changed > 50, "{changed}");
        let png = png_bytes(&[(*b"IHDR", vec![0; 13]), (*b"IEND", vec![])]);
        assert_eq!(png_chunks(&png).unwrap().len(), 2);
        let mut b = png.clone();
        assert!(m.mutate_png(&mut b));
        assert!(png_chunks(&b).is_some());
    }
}
