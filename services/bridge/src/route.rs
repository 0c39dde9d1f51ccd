//! A route: one topic of the catalogue carried one way between the bus and zenoh, and the zenoh key it
//! travels under: `gaze/<instance>/<topic>`, with `/jpeg` after a camera's topic when its frames are sent as
//! JPEG (so a viewer's preview and a tracker's raw frames of one camera never share a key). The instance is
//! the one whose bus the samples come from. Pure.

use crate::config::JpegConfig;
use gaze_common::msg::Eye;
use gaze_common::topics::{ALL_TOPICS, CAMERA};

/// The first part of every key.
pub const KEY_ROOT: &str = "gaze";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// From this instance's bus to zenoh.
    Export,
    /// From zenoh to this instance's bus.
    Import,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Route {
    pub direction: Direction,
    /// The catalogue's name (`gaze_common::topics`).
    pub topic: &'static str,
    /// The camera of a frame topic.
    pub camera: Option<Eye>,
    /// Exports: at most this many samples per second; `None`: every sample.
    pub rate_hz: Option<f64>,
    /// Frame exports: as grey JPEG.
    pub jpeg: Option<JpegConfig>,
}

fn known(topic: &str) -> Result<&'static str, String> {
    ALL_TOPICS
        .iter()
        .copied()
        .find(|t| *t == topic)
        .ok_or_else(|| format!("unknown topic {topic:?}: allowed {}", ALL_TOPICS.join(", ")))
}

fn camera(topic: &str) -> Option<Eye> {
    Eye::BOTH
        .into_iter()
        .find(|e| CAMERA[e.index()].name == topic)
}

impl Route {
    pub fn export(
        topic: &str,
        rate_hz: Option<f64>,
        jpeg: Option<JpegConfig>,
    ) -> Result<Self, String> {
        let topic = known(topic)?;
        let camera = camera(topic);
        if jpeg.is_some() && camera.is_none() {
            return Err(format!(
                "{topic} is not a camera: jpeg is allowed for camera/left and camera/right only"
            ));
        }
        Ok(Self {
            direction: Direction::Export,
            topic,
            camera,
            rate_hz,
            jpeg,
        })
    }

    /// Frames are imported raw only: a tracker reads YUYV, not a viewer's JPEG.
    pub fn import(topic: &str) -> Result<Self, String> {
        let topic = known(topic)?;
        Ok(Self {
            direction: Direction::Import,
            topic,
            camera: camera(topic),
            rate_hz: None,
            jpeg: None,
        })
    }

    /// The key after `gaze/<instance>/`.
    pub fn key_suffix(&self) -> String {
        match self.jpeg {
            Some(_) => format!("{}/jpeg", self.topic),
            None => self.topic.to_string(),
        }
    }

    /// The zenoh key of this route's samples, which come from `instance`'s bus.
    pub fn key(&self, instance: &str) -> String {
        format!("{KEY_ROOT}/{instance}/{}", self.key_suffix())
    }

    /// The route's heartbeat counters: samples handed on, dropped, and payload bytes handed on.
    pub fn counter_names(&self) -> [String; 3] {
        let dir = match self.direction {
            Direction::Export => "out",
            Direction::Import => "in",
        };
        let t = self.key_suffix();
        [
            format!("{dir} {t} sent"),
            format!("{dir} {t} dropped"),
            format!("{dir} {t} bytes"),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::msg::Name32;

    #[test]
    fn keys_name_the_source_instance_and_the_topic() {
        let r = Route::export("motor_state", None, None).unwrap();
        assert_eq!(r.key("gaze"), "gaze/gaze/motor_state");
        let raw = Route::export("camera/right", Some(15.0), None).unwrap();
        assert_eq!(
            (raw.camera, raw.key("robot")),
            (Some(Eye::Right), "gaze/robot/camera/right".into())
        );
        let jpeg = Route::export(
            "camera/right",
            None,
            Some(JpegConfig {
                scale: 2,
                quality: 80,
            }),
        )
        .unwrap();
        assert_eq!(jpeg.key("robot"), "gaze/robot/camera/right/jpeg");
        let imp = Route::import("target").unwrap();
        assert_eq!(
            (imp.direction, imp.key("remote")),
            (Direction::Import, "gaze/remote/target".into())
        );
    }

    #[test]
    fn unknown_topics_and_jpeg_of_a_message_are_refused_with_what_is_allowed() {
        let e = Route::export("camera", None, None).unwrap_err();
        assert!(e.contains("camera/left") && e.contains("health"), "{e}");
        let e = Route::export(
            "truth",
            None,
            Some(JpegConfig {
                scale: 1,
                quality: 90,
            }),
        )
        .unwrap_err();
        assert!(e.contains("camera/left and camera/right only"), "{e}");
        assert!(Route::import("control").is_err());
    }

    #[test]
    fn counter_names_fit_a_heartbeat() {
        let longest = Route::export(
            "camera/right",
            None,
            Some(JpegConfig {
                scale: 2,
                quality: 80,
            }),
        )
        .unwrap();
        for n in longest.counter_names() {
            assert!(n.len() <= 32, "{n}");
            assert_eq!(Name32::new(&n).as_str(), n);
        }
        assert_eq!(
            Route::import("target").unwrap().counter_names()[0],
            "in target sent"
        );
    }
}
