//! Time and success rate of the Panda IK on random reachable poses.
//! `cargo run --release -p clipgrasp-grasp --example ik_bench -- [N] [SEEDS] [ITERS]`
use std::time::Instant;

use clipgrasp_grasp::panda::{self, EndFrame, IkOptions, DOF, Q_MAX, Q_MIN};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(2000);
    let mut o = IkOptions::default();
    if let Some(s) = args.get(2).and_then(|s| s.parse().ok()) {
        o.seeds = s;
    }
    if let Some(s) = args.get(3).and_then(|s| s.parse().ok()) {
        o.max_iterations = s;
    }
    // Poses from uniformly random configurations (fixed generator, not the test's seed).
    let mut state: u64 = 99;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let targets: Vec<_> = (0..n)
        .map(|_| {
            let mut q = [0.0; DOF];
            for i in 0..DOF {
                q[i] = Q_MIN[i] + next() * (Q_MAX[i] - Q_MIN[i]);
            }
            panda::fk(&q, EndFrame::Tcp)
        })
        .collect();
    let t0 = Instant::now();
    let mut solved = 0;
    let mut iters = 0;
    for t in &targets {
        let s = panda::ik(t, EndFrame::Tcp, None, &o);
        solved += usize::from(s.reachable);
        iters += s.iterations;
    }
    let dt = t0.elapsed().as_secs_f64();
    println!(
        "{n} poses: solved {solved} ({:.2} %), {:.1} iterations/pose, {:.1} us/solve (single thread)",
        100.0 * solved as f64 / n as f64,
        iters as f64 / n as f64,
        1e6 * dt / n as f64
    );
}
