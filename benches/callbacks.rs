//! Criterion benchmarks of one recipe callback frame (`cargo bench --bench callbacks`): the bundled
//! clarinet recipe in Rhai and in Lua on the bundled sample, `Recipe::on_frame` as the session calls
//! it (sensor events, `on_frame`, the queued commands applied to the task set, sensor bindings).
//! Frames cycle through the recording, so the figure includes occlusions as the main job sees them;
//! criterion's warm-up makes it the warm-cache cost.

use criterion::{criterion_group, criterion_main, Criterion};
use primo::frame::SensorFrame;
use primo::script::Recipe;
use primo::tasks::TaskSet;
use std::hint::black_box;
use std::path::Path;
use std::sync::Arc;

fn clarinet(c: &mut Criterion, recipe_file: &str) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let skeleton = match primo::skeleton::file::load_skeleton_ron(&root.join("skeletons/humanoid.ron")) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("callbacks bench skipped: skeletons/humanoid.ron: {e}");
            return;
        }
    };
    let recording = match primo::recordings::c3d::read_c3d(&root.join("recordings/clarinet_synthetic.c3d")) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("callbacks bench skipped: {e}");
            return;
        }
    };
    let recipe_path = root.join("scripts").join(recipe_file);
    let mut recipe = match Recipe::load(&recipe_path, &skeleton, &[root.join("scripts")]) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("callbacks bench skipped: {e}");
            return;
        }
    };
    let names: Arc<[String]> = recording.sensor_names.clone().into();
    let frames: Vec<SensorFrame> =
        (0..recording.frame_count()).map(|f| SensorFrame::from_recording(&recording, &names, f)).collect();
    let mut tasks = TaskSet::new();
    recipe.install(&mut tasks, &skeleton);
    let mut next = 0;
    c.bench_function(&format!("on_frame/{recipe_file}"), |b| {
        b.iter(|| {
            let frame = &frames[next % frames.len()];
            next += 1;
            black_box(recipe.on_frame(frame, &mut tasks, &skeleton)).ok();
            // Logs (sensor lost/found) would pile up over millions of iterations.
            recipe.take_logs();
        })
    });
}

fn callbacks(c: &mut Criterion) {
    clarinet(c, "clarinet.rhai");
    clarinet(c, "clarinet.lua");
}

criterion_group!(benches, callbacks);
criterion_main!(benches);
