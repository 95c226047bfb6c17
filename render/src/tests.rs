use maca_sim::rollout::{RandomPolicy, run_episode};
use maca_sim::{MacaEnv, Scenario, Trace};

use super::*;

fn episode(seed: u64) -> Trace {
    let sc = Scenario::named("3u1o").unwrap();
    let mut env = MacaEnv::new(sc).unwrap();
    let mut policy = RandomPolicy::default();
    run_episode(&mut env, &mut policy, seed, true, true)
        .unwrap()
        .trace
        .unwrap()
}

#[test]
fn a_frame_is_size_squared_rgb_and_changes_with_the_step() {
    let t = episode(7);
    assert!(t.steps.len() > 3, "{}", t.steps.len());
    let view = square_view(&t.scenario, &t.steps);
    let a = rgb_frame(&t.scenario, &t.steps[..1], view, 160).unwrap();
    let b = rgb_frame(&t.scenario, &t.steps[..3], view, 160).unwrap();
    assert_eq!(a.len(), 160 * 160 * 3);
    assert_ne!(a, b, "two steps, two pictures");
    // Something besides the white background, and the same steps draw the same picture.
    assert!(a.iter().any(|&v| v != 255));
    assert_eq!(a, rgb_frame(&t.scenario, &t.steps[..1], view, 160).unwrap());
}

#[test]
fn bad_sizes_and_empty_steps_are_refused() {
    let t = episode(1);
    let view = square_view(&t.scenario, &t.steps);
    assert!(matches!(
        rgb_frame(&t.scenario, &t.steps, view, 10),
        Err(RenderError::Size(10))
    ));
    assert!(matches!(
        rgb_frame(&t.scenario, &[], view, 100),
        Err(RenderError::NoSteps)
    ));
}

#[test]
fn the_view_is_square_and_holds_the_arena() {
    let t = episode(3);
    let v = square_view(&t.scenario, &t.steps);
    assert!((v.x.1 - v.x.0 - (v.y.1 - v.y.0)).abs() < 1e-9);
    assert!(v.x.0 < 0.0 && v.x.1 > t.scenario.arena_width);
    assert!(v.y.0 < 0.0 && v.y.1 > t.scenario.arena_height);
}
