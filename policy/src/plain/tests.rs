//! Unit tests of the plain-Rust actor (moved out of plain.rs).

use super::*;

fn filled(obs_dim: usize, hidden: usize, x: f32) -> PlainActor {
    PlainActor {
        obs_dim,
        hidden,
        w1: vec![x; hidden * obs_dim],
        b1: vec![x; hidden],
        w2: vec![x; hidden * hidden],
        b2: vec![x; hidden],
        w3: vec![x; hidden],
        b3: x,
        w1t: Vec::new(),
        w2t: Vec::new(),
    }
    .with_transposes()
}

/// Every output of a hidden layer as the plain sequential sum over the inputs, from the
/// row-major weights: what the transposed kernel must reproduce bit for bit.
fn naive_forward(a: &PlainActor, obs: &[f32]) -> f32 {
    let layer = |w: &[f32], b: &[f32], x: &[f32]| -> Vec<f32> {
        w.chunks_exact(x.len())
            .zip(b)
            .map(|(row, bias)| {
                let mut s = 0.0f32;
                for (wv, xv) in row.iter().zip(x) {
                    s += wv * xv;
                }
                (s + bias).max(0.0)
            })
            .collect()
    };
    let h1 = layer(&a.w1, &a.b1, obs);
    let h2 = layer(&a.w2, &a.b2, &h1);
    (dot(&a.w3, &h2) + a.b3).tanh()
}

fn pseudo_random(obs_dim: usize, hidden: usize, seed: u32) -> PlainActor {
    let mut s = seed.wrapping_mul(2_654_435_761) | 1;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        (s >> 8) as f32 / (1u32 << 24) as f32 - 0.5
    };
    let n = hidden * obs_dim + 2 * hidden + hidden * hidden + hidden + 1;
    let v: Vec<f32> = (0..n).map(|_| next() * 0.3).collect();
    PlainActor::from_flat(obs_dim, hidden, &v).unwrap()
}

#[test]
fn a_hand_computed_forward() {
    // obs_dim 2, hidden 2. l1: rows [1, -1], [0.5, 2], biases 0, -1; x = (3, 1):
    // h1 = relu(3 - 1, 1.5 + 2 - 1) = (2, 2.5). l2: rows [1, 1], [-1, 0], biases 0.5, 0:
    // h2 = relu(4.5 + 0.5, -2) = (5, 0). out: [0.1, 7], bias -0.2: tanh(0.5 - 0.2).
    let a = PlainActor::from_flat(
        2,
        2,
        &[
            1.0, -1.0, 0.5, 2.0, 0.0, -1.0, 1.0, 1.0, -1.0, 0.0, 0.5, 0.0, 0.1, 7.0, -0.2,
        ],
    )
    .unwrap();
    let y = a.forward(&[3.0, 1.0], &mut Scratch::default());
    assert!((y - 0.3f32.tanh()).abs() < 1e-6, "{y}");
}

#[test]
fn the_transposed_kernel_is_the_sequential_sum_bit_for_bit() {
    // 256 (whole blocks), 70 (a block and a tail), 5 (only a tail), with the
    // instruction set this CPU dispatches to and with the portable build.
    for (d, h) in [(39, 256), (56, 70), (3, 5)] {
        let a = pseudo_random(d, h, (d * h) as u32);
        let mut scratch = Scratch::default();
        for k in 0..20 {
            let obs: Vec<f32> = (0..d)
                .map(|j| ((j * 7 + k * 13) % 23) as f32 * 0.37 - 4.0)
                .collect();
            let want = naive_forward(&a, &obs);
            let got = a.forward(&obs, &mut scratch);
            assert_eq!(got.to_bits(), want.to_bits(), "d {d} h {h} obs {k}");
            let mut h1 = Vec::new();
            dense_relu_t_portable(&a.w1t, &a.b1, &obs, &mut h1);
            assert_eq!(
                h1, scratch.h1,
                "portable and dispatched layer 1, d {d} h {h}"
            );
        }
    }
}

#[test]
fn blending_moves_every_weight_by_the_fraction() {
    let mut avg = filled(3, 2, 1.0);
    avg.blend_towards(&filled(3, 2, 3.0), 0.25).unwrap();
    // 1 + 0.25 (3 - 1) = 1.5, in every tensor including the scalar output bias.
    assert_eq!(avg, filled(3, 2, 1.5));
    avg.blend_towards(&filled(3, 2, -2.0), 1.0).unwrap();
    assert_eq!(avg, filled(3, 2, -2.0), "alpha = 1 copies");
    avg.blend_towards(&filled(3, 2, 7.0), 0.0).unwrap();
    assert_eq!(avg, filled(3, 2, -2.0), "alpha = 0 keeps");
    // Uneven weights: the blended transposes are the transposes of the blended weights.
    let mut avg = pseudo_random(3, 70, 1);
    avg.blend_towards(&pseudo_random(3, 70, 2), 0.3).unwrap();
    assert_eq!(avg.clone().with_transposes(), avg);
}

#[test]
fn blending_refuses_other_sizes_and_weights_outside_0_1() {
    let mut avg = filled(3, 2, 1.0);
    let e = avg.blend_towards(&filled(4, 2, 1.0), 0.5).unwrap_err();
    assert!(e.to_string().contains("4 and 2"), "{e}");
    assert!(avg.blend_towards(&filled(3, 2, 1.0), 1.5).is_err());
    assert!(avg.blend_towards(&filled(3, 2, 1.0), f32::NAN).is_err());
    assert_eq!(avg, filled(3, 2, 1.0), "a refused blend changes nothing");
}

#[test]
fn raw_values_round_trip_and_bad_ones_are_refused() {
    let mut a = filled(3, 2, 0.25);
    a.w2[3] = -9.5;
    a.b3 = 4.0;
    let a = a.with_transposes();
    assert_eq!(a.value_count(), 17);
    let mut bytes = vec![0u8; 68];
    a.write_le_f32(&mut bytes).unwrap();
    // The order: w1 (6), b1 (2), w2 (4: the 4th at value 11), b2, w3, b3 last.
    assert_eq!(&bytes[44..48], &(-9.5f32).to_le_bytes());
    assert_eq!(&bytes[64..68], &4.0f32.to_le_bytes());
    assert_eq!(PlainActor::from_le_f32(3, 2, &bytes).unwrap(), a);
    assert!(
        PlainActor::from_le_f32(2, 3, &bytes).is_err(),
        "other sizes"
    );
    assert!(
        PlainActor::from_le_f32(3, 2, &bytes[..64]).is_err(),
        "short"
    );
    assert!(a.write_le_f32(&mut [0u8; 64]).is_err());
    assert!(
        PlainActor::from_le_f32(3, 2, &bytes[..67]).is_err(),
        "a stray byte"
    );
    let flat: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    assert_eq!(PlainActor::from_flat(3, 2, &flat).unwrap(), a);
    assert!(PlainActor::from_flat(3, 2, &flat[..16]).is_err(), "short");
    bytes[0..4].copy_from_slice(&f32::NAN.to_le_bytes());
    assert!(PlainActor::from_le_f32(3, 2, &bytes).is_err(), "NaN");
    let mut inf = flat;
    inf[16] = f32::INFINITY;
    assert!(PlainActor::from_flat(3, 2, &inf).is_err(), "infinite");
}

#[test]
fn named_tensors_round_trip_through_safetensors() {
    let mut a = filled(3, 2, 0.0);
    for (k, w) in a.w1.iter_mut().enumerate() {
        *w = k as f32 * 0.5 - 1.0;
    }
    a.b3 = -0.75;
    let a = a.with_transposes();
    let bytes = a.to_safetensors(Default::default()).unwrap();
    let cfg = NetConfig {
        actor_hidden: 2,
        ..NetConfig::paper(3, 1)
    };
    assert_eq!(
        crate::weights::plain_actor_from_bytes(&cfg, &bytes).unwrap(),
        a
    );
    let names: Vec<String> = a.named_tensors("avg.").into_iter().map(|t| t.0).collect();
    assert_eq!(names[0], "avg.l1.weight");
    assert_eq!(names[5], "avg.out.bias");
}
