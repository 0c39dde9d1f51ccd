//! The bus within one process, on a scratch instance: what is sent arrives, and an instance whose ports are
//! gone leaves nothing in shared memory, not even iceoryx2's node counter segment.

use gaze_common::bus::{Bus, Instance, leftover_resources};
use gaze_common::msg::{Eye, FrameHeader, ImuSample};
use gaze_common::topics::IMU;
use gaze_test_support::ScratchInstance;
use std::time::Duration;

#[test]
fn frame_send_slice_delivers_the_bytes_and_their_length() {
    let inst = ScratchInstance::new("uf").unwrap();
    let bus = Bus::open(&inst, "unit").unwrap();
    let p = bus.frame_publisher(Eye::Right, 64).unwrap();
    let s = bus.frame_subscriber(Eye::Right).unwrap();
    let pixels: Vec<u8> = (0..48).collect();
    let header = FrameHeader {
        seq: 3,
        width: 4,
        ..Default::default()
    };
    assert_eq!(p.send_slice(header, &pixels).unwrap(), 1);
    let mut got = Vec::new();
    s.drain(|h, px| got.push((*h, px.to_vec()))).unwrap();
    assert_eq!(got.len(), 1);
    assert_eq!((got[0].0.seq, got[0].0.bytes_used), (3, 48));
    assert_eq!(got[0].1, pixels);
}

#[test]
fn in_process_round_trip_with_wakeup() {
    let inst = ScratchInstance::new("ut").unwrap();
    let bus = Bus::open(&inst, "unit").unwrap();
    let p = bus.publisher(&IMU).unwrap();
    let s = bus.subscriber(&IMU).unwrap();
    let sample = ImuSample {
        seq: 7,
        t_ns: 11,
        ..Default::default()
    };
    assert_eq!(p.send(sample).unwrap(), 1);
    let got = s.receive_timeout(Duration::from_secs(2)).unwrap();
    assert_eq!(got, Some(sample));
    // The node counter segment went as soon as the node was made (`bus::remove_node_counter`).
    let segment = domain_segment_files(&inst);
    assert!(segment.is_empty(), "{segment:?}");
    drop((p, s, bus));
    assert!(
        leftover_resources(&inst).is_empty(),
        "{:?}",
        leftover_resources(&inst)
    );
}

/// The instance's domain segment files in /dev/shm.
fn domain_segment_files(inst: &Instance) -> Vec<std::path::PathBuf> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy();
            name.starts_with(&inst.file_prefix()) && name.ends_with(".global_mgmt")
        })
        .collect()
}
