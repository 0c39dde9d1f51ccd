//! The plant: head on a neck on a moving platform, two eyes on servo gimbals, an IMU off the eyes, cameras,
//! and the target on a screen. No clock and no IO: the caller advances it, so the offline runner and a live
//! simulator step the same model.

pub mod servo;
