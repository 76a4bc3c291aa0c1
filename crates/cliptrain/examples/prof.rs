//! Rough timing of the parts of one training step (not a benchmark; for choosing shapes).
use std::time::Instant;

use clipgrasp_cliptrain::ScenePool;
use clipgrasp_cliptrain::{TrainClipConfig, Trainer};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut cfg = TrainClipConfig::default();
    let args: Vec<String> = std::env::args().collect();
    if args.len() > 1 {
        cfg = serde_json::from_str(&args[1])?;
    }
    let mut t = Trainer::new(cfg.clone())?;
    let seeds: Vec<u64> = (1000..1010).collect();
    let pool = ScenePool::render(&seeds, (3, 7), 4, 256, 2)?;
    for rep in 0..3 {
        let t0 = Instant::now();
        let batch = t.batch(&pool, rep)?;
        let t1 = Instant::now();
        let model = t.model(true)?;
        let t2 = Instant::now();
        let img = model.vision.forward(&batch.pixels)?;
        let t3 = Instant::now();
        let ids: Vec<Vec<u32>> = batch
            .texts
            .iter()
            .map(|s| t.ids(s))
            .collect::<Result<_, _>>()?;
        let txt = model.text.forward_batch(&ids)?;
        let t4 = Instant::now();
        let logits = t.logits(&model, &batch, false)?;
        let loss = t.batch_loss(&logits, &batch)?;
        let t5 = Instant::now();
        let g = loss.backward()?;
        let t6 = Instant::now();
        println!(
            "batch {:.0} ms, build {:.0} ms, vision fwd {:.0} ms, text fwd {:.0} ms, logits+loss {:.0} ms, backward {:.0} ms ({} texts, {} grads) {:?} {:?}",
            (t1 - t0).as_secs_f64() * 1e3,
            (t2 - t1).as_secs_f64() * 1e3,
            (t3 - t2).as_secs_f64() * 1e3,
            (t4 - t3).as_secs_f64() * 1e3,
            (t5 - t4).as_secs_f64() * 1e3,
            (t6 - t5).as_secs_f64() * 1e3,
            batch.texts.len(),
            g.get_ids().count(),
            img.dims(),
            txt.dims()
        );
    }
    for _ in 0..4 {
        let t0 = Instant::now();
        let st = t.train_step(&pool)?;
        println!(
            "train_step {:.0} ms (loss {:.3})",
            t0.elapsed().as_secs_f64() * 1e3,
            st.loss
        );
    }
    Ok(())
}
