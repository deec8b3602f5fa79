//! A counting allocator proves a projection tick allocates nothing in this crate's code, and measures clarabel's
//! own allocations per solve, attributed by the projector's thread-local "inside clarabel" flag (SPEC §5
//! allocation rule: 0 from hvla code per tick; clarabel's ≤ 1 per solve, measured).

mod projection_sim;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use hvla_safety::collision::CollisionConfig;
use hvla_safety::projection::{ProjectionConfig, inside_solver};
use nalgebra::Vector3;
use projection_sim::{DOWN_SEED, DT_S, N, RefGen, Sim, join, mirrored, pitched_down, resolved_rate};

thread_local! {
    // Per thread, so the test harness's own threads do not count against the one under test.
    static OURS: Cell<usize> = const { Cell::new(0) };
    static CLARABEL: Cell<usize> = const { Cell::new(0) };
}

struct CountingAllocator;

fn count() {
    let counter = if inside_solver() { &CLARABEL } else { &OURS };
    let _ = counter.try_with(|n| n.set(n.get() + 1));
}

// SAFETY: every method forwards to the system allocator unchanged; counting touches only const-initialized
// thread-local Cells (and `inside_solver`, which reads one), which neither allocate nor re-enter the allocator.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's: a non-zero-size layout.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc`/`realloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: `ptr`/`layout` describe a live System allocation; the caller guarantees `new_size`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn counts() -> (usize, usize) {
    (OURS.with(Cell::get), CLARABEL.with(Cell::get))
}

#[derive(Default, Debug)]
struct Tally {
    ticks: usize,
    solves: usize,
    ours: usize,
    clarabel: usize,
    /// The most clarabel allocations in one tick, and that tick's solves.
    worst_tick: (usize, usize),
}

/// Runs `ticks` ticks, counting allocations inside each `Sim::step` (FK, the pair query, the projection).
fn tally(s: &mut Sim, ticks: usize, mut reference: impl FnMut(&Sim) -> [f64; N]) -> Tally {
    let mut t = Tally::default();
    for _ in 0..ticks {
        let q_ref = reference(s);
        let (o0, c0) = counts();
        let r = s.step(&q_ref);
        let (o1, c1) = counts();
        r.expect("the scenario projects without failure");
        t.ticks += 1;
        t.solves += usize::from(s.out.solver.solves);
        t.ours += o1 - o0;
        t.clarabel += c1 - c0;
        if c1 - c0 > t.worst_tick.0 {
            t.worst_tick = (c1 - c0, usize::from(s.out.solver.solves));
        }
        assert!(
            c1 - c0 <= usize::from(s.out.solver.solves),
            "clarabel allocated {} times in {} solves",
            c1 - c0,
            s.out.solver.solves
        );
    }
    t
}

#[test]
fn a_projection_tick_allocates_nothing_of_ours_and_clarabel_is_measured() {
    let config = ProjectionConfig::default();

    // The arms driven into each other: projected ticks with more candidates than rows.
    let start = [0.0, 1.2, -1.0, 0.0, 0.0, 0.0];
    let q0 = join(&start, &mirrored(&start));
    let across = [-1.2, 1.2, -1.0, 0.0, 0.3, 0.0];
    let goal = join(&across, &mirrored(&across));
    let mut s = Sim::new(&config, CollisionConfig::default(), q0);
    let mut rg = RefGen::new(q0);
    // The first ticks too: the projector solved once at construction, when clarabel builds its timer tree.
    let cold = tally(&mut s, 60, |s| {
        rg.sync(&s.out);
        rg.next(&goal)
    });
    let warm = tally(&mut s, 600, |s| {
        rg.sync(&s.out);
        rg.next(&goal)
    });

    // The grippers pushed into the table through resolved rates.
    let down = pitched_down(Vector3::new(0.35, 0.3, 0.2), 60f64.to_radians());
    let left = projection_sim::ik(&s.model, &s.cell.world_T_base[0], DOWN_SEED, &down);
    let q0 = join(&left, &mirrored(&left));
    let mut s2 = Sim::new(&config, CollisionConfig::default(), q0);
    let frames = s2.frames(&q0);
    let hold = [frames[0].world_T_tcp, frames[1].world_T_tcp];
    let mut goal_p = [hold[0].translation.vector, hold[1].translation.vector];
    let _ = tally(&mut s2, 20, |s| std::array::from_fn(|i| s.q[i]));
    let table = tally(&mut s2, 400, |s| {
        for g in &mut goal_p {
            g.z -= 0.3 * DT_S;
        }
        let qd = resolved_rate(&s.frames(&s.q), &[Vector3::new(0.0, 0.0, -0.3); 2], &hold, &goal_p);
        std::array::from_fn(|i| s.q[i] + qd[i] * DT_S)
    });

    println!("first 60 ticks: {cold:?}");
    println!("arms:           {warm:?}");
    println!("table:          {table:?}");
    for (name, t) in [("first ticks", &cold), ("arms", &warm), ("table", &table)] {
        assert!(t.solves > 0, "{name}: the scenario is projected: {t:?}");
        assert_eq!(t.ours, 0, "{name}: allocations in hvla code per tick");
        let per_solve = t.clarabel as f64 / t.solves as f64;
        // Measured: exactly 1 (clarabel 0.11 re-creates one map of its timer tree in every solve).
        println!("{name}: clarabel allocations per solve: {per_solve:.3}");
        assert!(per_solve <= 1.0, "{name}: clarabel allocates {per_solve} per solve (SPEC: ≤ 1)");
    }
    assert!(warm.solves > warm.ticks / 2 && table.solves > table.ticks / 2, "mostly projected");
    // The counter works and the attribution flag is down outside the solver.
    let (o0, _) = counts();
    drop(std::hint::black_box(vec![1u8; 16]));
    assert!(counts().0 > o0 && !inside_solver());
}
