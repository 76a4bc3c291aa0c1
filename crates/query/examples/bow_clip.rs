//! Writes the hand-built bag-of-words test CLIP (`clipgrasp_query::testing`) into a folder:
//! `cargo run --release -p clipgrasp-query --example bow_clip -- <DIR> [DIM]`.

use anyhow::{anyhow, Context};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let dir = args.next().context("usage: bow_clip <DIR> [DIM]")?;
    let dim: usize = match args.next() {
        Some(d) => d
            .parse()
            .map_err(|_| anyhow!("DIM {d:?} is not a number"))?,
        None => 64,
    };
    clipgrasp_query::testing::write_bag_of_words_clip(std::path::Path::new(&dir), dim, 7)?;
    println!("{dir}");
    Ok(())
}
