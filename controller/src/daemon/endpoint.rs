//! One `mavlink.endpoints` entry: a connection string as the `mavlink` crate
//! writes them (`"udpin:0.0.0.0:14550"`, what `--mavlink CONN` gives), or a table
//! `{ uri = "...", profile = "full" | "radio" }` (`[[mavlink.endpoints]]`).

use std::fmt;

use aero_bridge::mav;
use serde::de::{self, MapAccess, Visitor};
use serde::ser::SerializeMap;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MavEndpoint {
    pub uri: String,
    /// A [`mav::Profile`] name; `None` picks one from the link (a serial link at
    /// ≤ 115200 baud is a radio). Kept as text so that the error names the key.
    pub profile: Option<String>,
}

impl From<&str> for MavEndpoint {
    fn from(uri: &str) -> Self {
        Self {
            uri: uri.to_owned(),
            profile: None,
        }
    }
}

impl MavEndpoint {
    /// Checks entry `i`; errors name the key (`mavlink.endpoints[1].profile`).
    pub fn resolve(&self, i: usize) -> Result<mav::EndpointConfig, String> {
        mav::Endpoint::parse(&self.uri).map_err(|e| match e {
            // The key and the value once, then what is wrong.
            mav::MavError::BadEndpoint { endpoint, reason } => {
                format!("mavlink.endpoints[{i}].uri = {endpoint:?}: {reason}")
            }
            other => format!("mavlink.endpoints[{i}].uri: {other}"),
        })?;
        let profile = match &self.profile {
            None => None,
            Some(p) => Some(
                mav::Profile::parse(p)
                    .map_err(|e| format!("mavlink.endpoints[{i}].profile = {p:?}: {e}"))?,
            ),
        };
        Ok(mav::EndpointConfig {
            uri: self.uri.clone(),
            profile,
        })
    }
}

impl Serialize for MavEndpoint {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match &self.profile {
            None => s.serialize_str(&self.uri),
            Some(p) => {
                let mut m = s.serialize_map(Some(2))?;
                m.serialize_entry("uri", &self.uri)?;
                m.serialize_entry("profile", p)?;
                m.end()
            }
        }
    }
}

impl<'de> Deserialize<'de> for MavEndpoint {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(EndpointVisitor)
    }
}

struct EndpointVisitor;

const FIELDS: &[&str] = &["uri", "profile"];

impl<'de> Visitor<'de> for EndpointVisitor {
    type Value = MavEndpoint;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a connection string or a table { uri, profile }")
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<MavEndpoint, E> {
        Ok(v.into())
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<MavEndpoint, A::Error> {
        let (mut uri, mut profile) = (None, None);
        while let Some(key) = map.next_key::<String>()? {
            match key.as_str() {
                "uri" => uri = Some(map.next_value::<String>()?),
                "profile" => profile = Some(map.next_value::<String>()?),
                other => return Err(de::Error::unknown_field(other, FIELDS)),
            }
        }
        Ok(MavEndpoint {
            uri: uri.ok_or_else(|| de::Error::missing_field("uri"))?,
            profile,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Deserialize, Serialize, Debug)]
    struct Doc {
        endpoints: Vec<MavEndpoint>,
    }

    #[test]
    fn strings_and_tables_round_trip() {
        let doc: Doc = toml::from_str(
            r#"
endpoints = ["udpin:0.0.0.0:14550"]
"#,
        )
        .unwrap();
        assert_eq!(
            doc.endpoints,
            vec![MavEndpoint::from("udpin:0.0.0.0:14550")]
        );
        let doc: Doc = toml::from_str(
            r#"
[[endpoints]]
uri = "udpout:127.0.0.1:14550"
[[endpoints]]
uri = "serial:/dev/ttyUSB0:57600"
profile = "radio"
"#,
        )
        .unwrap();
        assert_eq!(doc.endpoints[1].profile.as_deref(), Some("radio"));
        let again: Doc = toml::from_str(&toml::to_string(&doc).unwrap()).unwrap();
        assert_eq!(again.endpoints, doc.endpoints);
    }

    #[test]
    fn errors_name_the_key() {
        let bad = MavEndpoint {
            uri: "udpin:0.0.0.0:14550".into(),
            profile: Some("fast".into()),
        };
        let e = bad.resolve(1).unwrap_err();
        assert!(e.starts_with("mavlink.endpoints[1].profile"), "{e}");
        assert!(e.contains("\"radio\""), "{e}");
        let e = MavEndpoint::from("http:x").resolve(0).unwrap_err();
        assert!(e.starts_with("mavlink.endpoints[0].uri"), "{e}");
        let e = toml::from_str::<Doc>("[[endpoints]]\nuri = \"udpin:0.0.0.0:1\"\nrate = 1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("rate") && e.contains("endpoints"), "{e}");
        assert!(toml::from_str::<Doc>("[[endpoints]]\nprofile = \"radio\"\n").is_err());
    }
}
