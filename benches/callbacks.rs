//! Criterion benchmarks of one recipe frame (`cargo bench --bench callbacks`): the bundled clarinet
//! recipe in Rhai and in Lua on the bundled sample, `Recipe::on_frame` as the session calls it
//! (sensor events, `on_frame`, the queued commands applied to the task set, sensor bindings and goal
//! expressions). `clarinet.*` declares its hand and head goals as expressions, which primo
//! evaluates; `clarinet_callback.*` computes the same goals in an `on_frame` callback.
//! Frames cycle through the recording, so the figure includes occlusions as the main job sees them;
//! criterion's warm-up makes it the warm-cache cost. The `/time_budget` variants run with a time
//! budget per callback (as an online session sets it), which adds reading the clock every few
//! hundred operations.

use criterion::{criterion_group, criterion_main, Criterion};
use primo::frame::SensorFrame;
use primo::script::Recipe;
use primo::tasks::TaskSet;
use std::hint::black_box;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

fn clarinet(c: &mut Criterion, recipe_file: &str, time_budget: Option<Duration>) {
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
    recipe.set_callback_time_budget(time_budget);
    let mut tasks = TaskSet::new();
    recipe.install(&mut tasks, &skeleton);
    let mut next = 0;
    let name = match time_budget {
        Some(_) => format!("on_frame/{recipe_file}/time_budget"),
        None => format!("on_frame/{recipe_file}"),
    };
    c.bench_function(&name, |b| {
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
    // Half the frame period of a 1 kHz device: never reached by these recipes, only checked.
    let half_ms = Some(Duration::from_micros(500));
    for file in ["clarinet.rhai", "clarinet.lua", "clarinet_callback.rhai", "clarinet_callback.lua"] {
        clarinet(c, file, None);
        clarinet(c, file, half_ms);
    }
}

criterion_group!(benches, callbacks);
criterion_main!(benches);
