//! One side of the cross-process round trip, `gaze-roundtrip send|check` in the instance `GAZE_INSTANCE`
//! names (tests/tests/roundtrip.rs starts both sides; the sides are `gaze_tests::roundtrip`).

use anyhow::{Result, bail};
use gaze_common::bus::Instance;
use gaze_tests::roundtrip;

fn main() -> Result<()> {
    let role = std::env::args().nth(1).unwrap_or_default();
    let instance = Instance::from_env()?;
    match role.as_str() {
        "send" => roundtrip::send(&instance),
        "check" => roundtrip::check(&instance),
        _ => bail!("usage: gaze-roundtrip send|check"),
    }
}
