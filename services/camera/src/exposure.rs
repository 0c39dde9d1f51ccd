//! Manual exposure, set and read back: the mid-exposure time stamps need the exposure the camera really
//! uses, and a camera on auto-exposure changes it with the light (and, with its priority on, lowers the
//! frame rate in the dark to expose longer).

use crate::device::V4l2;
use crate::errno::{again, unplugged};
use std::io;

/// Control ids and values (linux/v4l2-controls.h).
pub const EXPOSURE_AUTO: u32 = 0x009a_0901;
pub const EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
pub const EXPOSURE_AUTO_PRIORITY: u32 = 0x009a_0903;
pub const EXPOSURE_MANUAL: i32 = 1;
/// `EXPOSURE_ABSOLUTE` counts 100 µs.
pub const UNIT_NS: u64 = 100_000;

/// The exposure the time stamps are computed with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Exposure {
    pub ns: u64,
    /// Read back from the camera (else the config's value, assumed: the camera would not set it).
    pub granted: bool,
}

/// Sets manual exposure of `exposure_s` with the auto-exposure priority off, and reads back what the camera
/// took (it rounds and clamps). A camera without these controls, or that refuses them, keeps its own
/// exposure: the config's value is then assumed, with a warning. An error only if the device is gone.
pub fn set_manual<D: V4l2>(dev: &mut D, exposure_s: f64) -> io::Result<Exposure> {
    let assumed = Exposure {
        ns: (exposure_s * 1e9) as u64,
        granted: false,
    };
    match set_and_read(dev, exposure_s) {
        Ok((EXPOSURE_MANUAL, units)) if units > 0 => Ok(Exposure {
            ns: units as u64 * UNIT_NS,
            granted: true,
        }),
        Ok((mode, units)) => {
            tracing::warn!(
                mode,
                units,
                "the camera stays on its own exposure; time stamps assume {exposure_s} s"
            );
            Ok(assumed)
        }
        Err(e) if unplugged(&e) => Err(e),
        Err(e) => {
            tracing::warn!("exposure cannot be set ({e}); time stamps assume {exposure_s} s");
            Ok(assumed)
        }
    }
}

/// Manual mode first (the absolute value is ignored in the auto modes), then the value; returns the mode
/// and value read back.
fn set_and_read<D: V4l2>(dev: &mut D, exposure_s: f64) -> io::Result<(i32, i32)> {
    let units = (exposure_s * 1e9 / UNIT_NS as f64).round().max(1.0) as i32;
    again(|| dev.set_control(EXPOSURE_AUTO, EXPOSURE_MANUAL))?;
    // Not every camera has the priority control; one without it does not lower its rate either.
    if let Err(e) = again(|| dev.set_control(EXPOSURE_AUTO_PRIORITY, 0)) {
        if unplugged(&e) {
            return Err(e);
        }
        tracing::debug!("no auto-exposure priority to turn off: {e}");
    }
    again(|| dev.set_control(EXPOSURE_ABSOLUTE, units))?;
    Ok((
        again(|| dev.get_control(EXPOSURE_AUTO))?,
        again(|| dev.get_control(EXPOSURE_ABSOLUTE))?,
    ))
}
