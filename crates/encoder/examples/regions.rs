//! Region proposals of one image, drawn: `cargo run --release -p clipgrasp-encoder --example
//! regions -- <image> <out.png> [k1,k2,...]`. Writes the image and one panel per level (each
//! region in a random colour) side by side, and prints the region count per level.

use clipgrasp_encoder::{
    paint_level, side_by_side, Felzenszwalb, FelzenszwalbParams, RegionProposer,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        return Err("usage: regions <image> <out.png> [k1,k2,...]".into());
    }
    let img = clipgrasp_encoder::preprocess::load_rgb(std::path::Path::new(&args[1]))?;
    let mut params = FelzenszwalbParams::default();
    if let Some(ks) = args.get(3) {
        params.scales = ks
            .split(',')
            .map(|k| k.trim().parse::<f32>())
            .collect::<Result<_, _>>()?;
    }
    let fh = Felzenszwalb { params };
    let t = std::time::Instant::now();
    let levels = fh.propose(&img)?;
    println!("{:.1} ms", t.elapsed().as_secs_f64() * 1e3);
    let mut panels = vec![img.clone()];
    for (k, l) in levels.iter().enumerate() {
        let labels = paint_level(l)?;
        println!("level {k}: {} regions", l.regions.len());
        let colour = |r: u32| {
            let h = (r as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            image::Rgb([(h >> 8) as u8, (h >> 24) as u8, (h >> 40) as u8])
        };
        panels.push(image::RgbImage::from_fn(
            img.width(),
            img.height(),
            |x, y| colour(labels[(y * img.width() + x) as usize]),
        ));
    }
    side_by_side(&panels).save(&args[2])?;
    Ok(())
}
