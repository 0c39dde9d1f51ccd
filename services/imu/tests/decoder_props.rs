//! Property tests of the streaming decoder: no input panics it, and good frames hidden in garbage are all
//! recovered, whatever the chunking.

use gaze_imu::decoder::Decoder;
use gaze_imu::frame::encode;
use proptest::prelude::*;

fn drain(d: &mut Decoder, out: &mut Vec<(u8, Vec<u8>)>) {
    while let Some(f) = d.next_frame() {
        out.push((f.mid, f.data.to_vec()));
    }
}

fn no_preamble_byte() -> impl Strategy<Value = u8> {
    any::<u8>().prop_map(|b| if b == 0xFA { 0xFB } else { b })
}

/// Garbage that holds no preamble, so that it cannot hide a frame start (a real line's noise can; the
/// decoder still recovers, which the other property checks without an exact count).
fn garbage() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(no_preamble_byte(), 0..40)
}

/// Data without a preamble: data that holds a whole valid frame is ambiguous on the wire (the decoder
/// takes the inner frame, see `decoder::scan`), so exact recovery is only defined without it.
fn message() -> impl Strategy<Value = (u8, Vec<u8>)> {
    (
        any::<u8>(),
        prop::collection::vec(no_preamble_byte(), 0..300),
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn any_bytes_in_any_chunks_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..2000),
                                          cut in 1usize..64, idle_every in 1usize..8) {
        let mut d = Decoder::default();
        let mut out = Vec::new();
        for (i, chunk) in bytes.chunks(cut).enumerate() {
            d.push(chunk);
            drain(&mut d, &mut out);
            if i % idle_every == 0 {
                d.idle();
                drain(&mut d, &mut out);
            }
        }
        prop_assert!(d.stats().frames as usize == out.len());
    }

    #[test]
    fn frames_in_garbage_are_all_recovered(items in prop::collection::vec((garbage(), message()), 1..20),
                                           tail in garbage(), cut in 1usize..97) {
        let mut stream = Vec::new();
        for (g, (mid, data)) in &items {
            stream.extend_from_slice(g);
            stream.extend_from_slice(&encode(*mid, data).unwrap());
        }
        stream.extend_from_slice(&tail);
        let mut d = Decoder::default();
        let mut out = Vec::new();
        for chunk in stream.chunks(cut) {
            d.push(chunk);
            drain(&mut d, &mut out);
        }
        let want: Vec<(u8, Vec<u8>)> = items.iter().map(|(_, m)| m.clone()).collect();
        prop_assert_eq!(out, want);
        let garbage_len: usize = items.iter().map(|(g, _)| g.len()).sum::<usize>() + tail.len();
        prop_assert_eq!(d.stats().garbage_bytes as usize, garbage_len);
        prop_assert_eq!(d.stats().errors(), 0);
    }

    #[test]
    fn damaged_frames_are_counted_and_their_neighbours_kept(
        msgs in prop::collection::vec((1u8..0xFF, prop::collection::vec(no_preamble_byte(), 1..60)), 3..20),
        damage in prop::collection::vec(any::<bool>(), 20),
        truncate in prop::collection::vec(any::<bool>(), 20),
    ) {
        // Damage every other frame at most (two damaged frames in a row would look like one damaged span).
        let mut stream = Vec::new();
        let mut want = Vec::new();
        let (mut bad, mut cut) = (0, 0);
        let mut prev_damaged = true;
        for (i, (mid, data)) in msgs.iter().enumerate() {
            let mut f = encode(*mid, data).unwrap();
            let last = i == msgs.len() - 1;
            if damage[i] && !prev_damaged && !last {
                if truncate[i] {
                    f.truncate(f.len() - 1 - data.len() / 2 - 1);
                    cut += 1;
                } else {
                    *f.last_mut().unwrap() ^= 0x01;
                    bad += 1;
                }
                prev_damaged = true;
            } else {
                want.push((*mid, data.clone()));
                prev_damaged = false;
            }
            stream.extend_from_slice(&f);
        }
        let mut d = Decoder::default();
        let mut out = Vec::new();
        d.push(&stream);
        drain(&mut d, &mut out);
        d.idle();
        drain(&mut d, &mut out);
        prop_assert_eq!(out, want);
        prop_assert_eq!(d.stats().bad_checksum, bad);
        prop_assert_eq!(d.stats().truncated, cut);
    }
}
