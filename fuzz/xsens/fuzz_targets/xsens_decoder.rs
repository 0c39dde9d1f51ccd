//! Any bytes, cut into any chunks, with idle gaps anywhere: the decoder never panics, its counts add up,
//! and every frame it returns is well formed and parses (or is refused cleanly) as a command, a reply and
//! MTData of several layouts.
#![no_main]

use gaze_imu::decoder::Decoder;
use gaze_imu::frame::encode;
use gaze_imu::message::{Command, Reply};
use gaze_imu::mtdata::{MtData, OutputFormat, OutputMode, OutputSettings};
use libfuzzer_sys::fuzz_target;

fn formats() -> [OutputFormat; 3] {
    let f = |m, s| OutputFormat::new(OutputMode(m), OutputSettings(s)).unwrap();
    [
        f(
            OutputMode::CALIB | OutputMode::ORIENT,
            OutputSettings::SAMPLE_COUNTER,
        ),
        f(
            OutputMode::TEMP | OutputMode::CALIB | OutputMode::ORIENT | OutputMode::STATUS,
            OutputSettings::EULER | OutputSettings::SAMPLE_COUNTER,
        ),
        f(
            OutputMode::ORIENT,
            OutputSettings::MATRIX | OutputSettings::NO_MAG,
        ),
    ]
}

fuzz_target!(|input: &[u8]| {
    // The first byte shapes the chunking (1..=64 bytes) and how often the line goes idle.
    let Some((&shape, bytes)) = input.split_first() else {
        return;
    };
    let chunk = 1 + (shape & 0x3F) as usize;
    let idle_every = 1 + (shape >> 6) as usize;
    let small = shape & 1 == 1;
    let mut d = if small {
        Decoder::new(254)
    } else {
        Decoder::default()
    };
    let formats = formats();
    let mut frames = 0u64;
    let mut last_end = 0u64;
    for (i, piece) in bytes.chunks(chunk).enumerate() {
        d.push(piece);
        let idle = i % idle_every == 0;
        for pass in 0..2 {
            if pass == 1 {
                if !idle {
                    break;
                }
                d.idle();
            }
            let pushed = d.offset();
            while let Some(f) = d.next_frame() {
                frames += 1;
                assert!(f.end > last_end && f.end <= pushed);
                last_end = f.end;
                // What came out re-encodes to a frame the decoder takes back unchanged, once the line is
                // idle (a last data byte `FA` before a checksum `FF` looks like a frame start). Data holding
                // `FA FF` is left out: with another header or checksum it can hide a frame of its own.
                if !f.data.windows(2).any(|w| w == [0xFA, 0xFF]) {
                    let again = encode(f.mid, f.data).unwrap();
                    let mut d2 = Decoder::default();
                    d2.push(&again);
                    d2.idle();
                    let g = d2.next_frame().unwrap();
                    assert_eq!((g.mid, g.data), (f.mid, f.data));
                }
                let _ = Command::from_frame(&f);
                if let Reply::MtData(data) = Reply::from_frame(&f) {
                    for fmt in &formats {
                        if let Ok(m) = MtData::parse(fmt, data) {
                            assert_eq!(m.encode(fmt), data);
                            let _ = m.orientation.map(|o| o.to_wxyz());
                        }
                    }
                }
            }
        }
    }
    let s = d.stats();
    assert_eq!(s.frames, frames);
    assert!(s.garbage_bytes <= bytes.len() as u64);
    assert!(d.consumed() <= d.offset());
});
