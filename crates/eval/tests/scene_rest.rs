//! Generated scenes in MuJoCo at rest: with nothing touching them, no object of a scene moves
//! more than 1 mm in 2 s of simulation (the generator's `scene.xml`, its convex pieces and
//! densities, on the table). Needs `$MUJOCO_LIB` (`.ci/mujoco-setup.sh`); without it the test
//! says so and passes, unless `CLIPGRASP_REQUIRE_MUJOCO` is set (CI).

use std::path::Path;

use clipgrasp_physics::{rest_drift, SceneLayout};
use clipgrasp_synth::{generate, scene_mjcf, SynthConfig};

#[test]
fn generated_scenes_rest() {
    if let Err(e) = clipgrasp_physics::library() {
        assert!(
            std::env::var_os("CLIPGRASP_REQUIRE_MUJOCO").is_none(),
            "CLIPGRASP_REQUIRE_MUJOCO is set: {e}"
        );
        eprintln!("SKIPPED (MuJoCo missing): {e}");
        return;
    }
    let mut worst = (0.0f64, 0u64, 0u16, String::new());
    for seed in 0..12u64 {
        let cfg = SynthConfig {
            seed,
            objects: 5,
            ..SynthConfig::default()
        };
        let scene = generate(&cfg).expect("scene");
        let layout =
            SceneLayout::parse(Path::new("scene.xml"), scene_mjcf(&scene)).expect("layout");
        let (d, id) = rest_drift(&layout, 2.0).expect("simulate");
        let class = scene
            .objects
            .iter()
            .find(|o| o.id == id)
            .map(|o| o.class.clone())
            .unwrap_or_default();
        eprintln!("seed {seed}: {:.3} mm ({class} {id})", d * 1e3);
        if d > worst.0 {
            worst = (d, seed, id, class);
        }
    }
    assert!(
        worst.0 < 0.001,
        "seed {} object {} ({}) moved {:.2} mm",
        worst.1,
        worst.2,
        worst.3,
        worst.0 * 1e3
    );
}
