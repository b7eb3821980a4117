//! The channels of a recording: topic, schema and encodings, each written once at the start.
//!
//! Every channel carries JSON messages (`json`) with a JSON Schema (`jsonschema`): Foxglove's
//! own for the scene, the transforms and the log, this project's for the rest. The schemas are
//! files beside this one.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

/// One channel of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Channel {
    pub topic: &'static str,
    /// The schema's name (its `title`).
    pub schema: &'static str,
    /// The JSON Schema, in full.
    pub schema_text: &'static str,
}

/// The schemas' encoding.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// The messages' encoding.
pub const MESSAGE_ENCODING: &str = "json";

pub const SCENE: Channel = Channel {
    topic: "/formation/scene",
    schema: "foxglove.SceneUpdate",
    schema_text: include_str!("schemas/foxglove.SceneUpdate.json"),
};
pub const TF: Channel = Channel {
    topic: "/tf",
    schema: "foxglove.FrameTransforms",
    schema_text: include_str!("schemas/foxglove.FrameTransforms.json"),
};
pub const SYMMETRY: Channel = Channel {
    topic: "/formation/symmetry",
    schema: "formation.Symmetry",
    schema_text: include_str!("schemas/formation.Symmetry.json"),
};
pub const TIMING: Channel = Channel {
    topic: "/plant/timing",
    schema: "formation.PlantTiming",
    schema_text: include_str!("schemas/formation.PlantTiming.json"),
};
pub const EVENTS: Channel = Channel {
    topic: "/supervisor/events",
    schema: "foxglove.Log",
    schema_text: include_str!("schemas/foxglove.Log.json"),
};
pub const STEP: Channel = Channel {
    topic: "/replay/step",
    schema: "formation.ReplayStep",
    schema_text: include_str!("schemas/formation.ReplayStep.json"),
};
pub const KEYFRAME: Channel = Channel {
    topic: "/replay/keyframe",
    schema: "formation.ReplayKeyframe",
    schema_text: include_str!("schemas/formation.ReplayKeyframe.json"),
};

/// Every channel, in the order they are added.
pub const ALL: [Channel; 7] = [SCENE, TF, SYMMETRY, TIMING, EVENTS, STEP, KEYFRAME];

/// The metadata record of the run: the scenario's fields.
pub const RUN_METADATA: &str = "formation.run";
/// The metadata record of the build: version, git commit, compiler, target.
pub const BUILD_METADATA: &str = "formation.build";
/// The attachment holding the scenario as TOML.
pub const SCENARIO_ATTACHMENT: &str = "scenario.toml";
/// The attachment holding the run's final report (as `supervisor run --json` prints it).
pub const REPORT_ATTACHMENT: &str = "report.json";

/// The ids the writer gave the channels.
#[derive(Debug, Clone, Copy)]
pub struct ChannelIds {
    pub scene: u16,
    pub tf: u16,
    pub symmetry: u16,
    pub timing: u16,
    pub events: u16,
    pub step: u16,
    pub keyframe: u16,
}

impl ChannelIds {
    /// Adds every schema and channel to `writer`.
    pub fn add<W: Write + Seek>(writer: &mut mcap::Writer<W>) -> mcap::McapResult<Self> {
        let mut ids = [0u16; ALL.len()];
        for (id, c) in ids.iter_mut().zip(ALL) {
            let schema = writer.add_schema(c.schema, SCHEMA_ENCODING, c.schema_text.as_bytes())?;
            *id = writer.add_channel(schema, c.topic, MESSAGE_ENCODING, &BTreeMap::new())?;
        }
        let [scene, tf, symmetry, timing, events, step, keyframe] = ids;
        Ok(Self {
            scene,
            tf,
            symmetry,
            timing,
            events,
            step,
            keyframe,
        })
    }
}

impl ChannelIds {
    /// Each channel's place in [`ALL`] as its id: the ids of a recording without a file.
    pub fn positions() -> Self {
        Self {
            scene: 0,
            tf: 1,
            symmetry: 2,
            timing: 3,
            events: 4,
            step: 5,
            keyframe: 6,
        }
    }

    /// The place in [`ALL`] of the channel whose id is `id`.
    pub fn place_of(&self, id: u16) -> usize {
        [
            self.scene,
            self.tf,
            self.symmetry,
            self.timing,
            self.events,
            self.step,
            self.keyframe,
        ]
        .iter()
        .position(|&c| c == id)
        .unwrap_or(usize::MAX)
    }
}

/// The build of this executable, as `formation.build` records it.
pub fn build_metadata() -> BTreeMap<String, String> {
    [
        ("version", env!("CARGO_PKG_VERSION")),
        ("git_commit", env!("FORMATION_GIT_COMMIT")),
        ("rustc", env!("FORMATION_RUSTC")),
        ("target", env!("FORMATION_TARGET")),
        (
            "profile",
            if cfg!(debug_assertions) {
                "debug"
            } else {
                "release"
            },
        ),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_schema_is_json_whose_title_is_its_name() {
        for c in ALL {
            let schema: serde_json::Value = serde_json::from_str(c.schema_text).unwrap();
            assert_eq!(schema["title"], c.schema, "{}", c.topic);
        }
    }

    #[test]
    fn a_scene_entity_requires_every_field_foxglove_marks_required() {
        let schema: serde_json::Value = serde_json::from_str(SCENE.schema_text).unwrap();
        let entity = &schema["properties"]["entities"]["items"];
        let required: Vec<&str> = entity["required"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        for field in [
            "timestamp",
            "frame_id",
            "id",
            "lifetime",
            "frame_locked",
            "metadata",
            "arrows",
            "cubes",
            "spheres",
            "cylinders",
            "lines",
            "triangles",
            "texts",
            "models",
        ] {
            assert!(required.contains(&field), "{field}");
        }
    }
}
