//! Micro-benchmarks: one agent's law evaluation (what an agent process does every tick) and the
//! analysis of a large formation.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use formation::analysis::{DenseSpectrum, q_matrix, spectrum, steady_state};
use formation::{FormationSetup, FormationSpec};
use formation::{Law, SymmetryMeter, Vector2};

fn setup(n: usize, law: Law) -> FormationSetup {
    FormationSpec {
        n,
        law,
        leader: (n / 2).into(),
        ..FormationSpec::default()
    }
    .build()
    .expect("valid scenario")
}

fn agent_law(c: &mut Criterion) {
    for law in [Law::Rotational, Law::Augmented, Law::Maneuver] {
        let s = setup(1024, law);
        let leader = s.formation.agent_law(s.formation.leader());
        let p = Vector2::new(0.3, -1.2);
        let nbrs = [Vector2::new(1.0, 0.5), Vector2::new(-0.7, 0.2)];
        c.bench_function(&format!("agent_command/{law}/leader"), |b| {
            b.iter(|| leader.command(black_box(1.25), black_box(p), black_box(&nbrs)))
        });
    }
}

fn analysis(c: &mut Criterion) {
    let s = setup(1024, Law::Augmented);
    let mut g = c.benchmark_group("analysis_n1024");
    g.sample_size(10);
    g.bench_function("spectrum", |b| b.iter(|| spectrum(black_box(&s.formation))));
    g.bench_function("steady_state", |b| {
        b.iter(|| steady_state(black_box(&s.formation), &s.initial))
    });
    let meter = SymmetryMeter::new(&s.formation);
    g.bench_function("symmetry_cnv_full", |b| {
        b.iter(|| meter.measure(black_box(&s.initial)))
    });
    g.bench_function("scenario_build", |b| b.iter(|| black_box(&s.spec).build()));
    g.finish();

    let small = setup(128, Law::Augmented);
    let mut g = c.benchmark_group("analysis_n128");
    g.sample_size(10);
    g.bench_function("spectrum_structured", |b| {
        b.iter(|| spectrum(black_box(&small.formation)))
    });
    let q = q_matrix(&small.formation);
    g.bench_function("spectrum_dense_q", |b| {
        b.iter(|| DenseSpectrum::of(black_box(&q)))
    });
    g.finish();
}

criterion_group!(benches, agent_law, analysis);
criterion_main!(benches);
