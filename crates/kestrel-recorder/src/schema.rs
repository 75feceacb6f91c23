//! Schemas of the logged messages: protobuf `FileDescriptorSet`s (schema
//! encoding `protobuf`) and JSON Schemas (schema encoding `jsonschema`).
//!
//! The protobuf descriptors are built in code from the field tables of
//! [`crate::record`] (no `.proto` compiler): one file `kestrel/log.proto`,
//! package `kestrel`, proto3, holding `Header`, the enum `EventLevel` and
//! one message per [`Topic`]. Every schema record carries that whole set, its
//! schema name selects the message (`kestrel.ImuSample`, ...).
//!
//! JSON Schemas:
//! Derived from the JSON of a default instance of each message, so the schema
//! cannot drift from what is written: `u64`/`u32` fields become `integer`
//! (minimum 0), `f64` fields `number`, fixed-size arrays `array` with
//! `minItems == maxItems`, the header a nested `object`.

use crate::proto::ProtoMessage;
use crate::record::{EventLevel, Recordable, Topic};
use kestrel_bus::msg::*;
use prost::Message as _;
use prost_types::{
    EnumDescriptorProto, EnumValueDescriptorProto, FileDescriptorProto, FileDescriptorSet,
};
use serde_json::{Map, Value, json};

/// The protobuf descriptors of every logged message (see the module docs).
pub fn file_descriptor_set() -> FileDescriptorSet {
    let message_type = vec![
        Header::descriptor(),
        ImuSample::descriptor(),
        PoseSample::descriptor(),
        AttitudeSetpoint::descriptor(),
        ActuatorCommand::descriptor(),
        PlantTruth::descriptor(),
        PositionSetpoint::descriptor(),
        ProcessStatus::descriptor(),
        LockstepAck::descriptor(),
        crate::LogEvent::descriptor(),
        GpsFix::descriptor(),
    ];
    let level = EnumDescriptorProto {
        name: Some("EventLevel".into()),
        value: EventLevel::ALL
            .iter()
            .map(|l| EnumValueDescriptorProto {
                name: Some(l.name().to_ascii_uppercase()),
                number: Some(*l as i32),
                options: None,
            })
            .collect(),
        ..EnumDescriptorProto::default()
    };
    FileDescriptorSet {
        file: vec![FileDescriptorProto {
            name: Some("kestrel/log.proto".into()),
            package: Some("kestrel".into()),
            message_type,
            enum_type: vec![level],
            syntax: Some("proto3".into()),
            ..FileDescriptorProto::default()
        }],
    }
}

/// [`file_descriptor_set`] in its binary protobuf form (an MCAP schema's data).
pub fn file_descriptor_set_bytes() -> Vec<u8> {
    file_descriptor_set().encode_to_vec()
}

fn infer(v: &Value) -> Value {
    match v {
        Value::Null => json!({}),
        Value::Bool(_) => json!({ "type": "boolean" }),
        Value::Number(n) if n.is_f64() => json!({ "type": "number" }),
        Value::Number(n) if n.is_u64() => json!({ "type": "integer", "minimum": 0 }),
        Value::Number(_) => json!({ "type": "integer" }),
        Value::String(_) => json!({ "type": "string" }),
        Value::Array(items) => {
            let item = items.first().map(infer).unwrap_or_else(|| json!({}));
            json!({
                "type": "array",
                "items": item,
                "minItems": items.len(),
                "maxItems": items.len(),
            })
        }
        Value::Object(fields) => {
            let mut props = Map::new();
            for (k, val) in fields {
                props.insert(k.clone(), infer(val));
            }
            let required: Vec<Value> = fields.keys().map(|k| Value::String(k.clone())).collect();
            json!({
                "type": "object",
                "properties": props,
                "required": required,
                "additionalProperties": false,
            })
        }
    }
}

/// The JSON Schema of `T`'s JSON form, with `title` = its schema name.
pub fn json_schema<T: Recordable>() -> serde_json::Result<Value> {
    let mut buf = Vec::new();
    T::schema_sample().write_json(&mut buf)?;
    let sample: Value = serde_json::from_slice(&buf)?;
    let mut schema = infer(&sample);
    if let Value::Object(m) = &mut schema {
        m.insert("title".into(), Value::String(T::TOPIC.schema_name().into()));
        m.insert(
            "$schema".into(),
            Value::String("http://json-schema.org/draft-07/schema#".into()),
        );
        if T::TOPIC == Topic::Event
            && let Some(Value::Object(props)) = m.get_mut("properties")
        {
            props.insert(
                "level".into(),
                json!({ "type": "string", "enum": ["debug", "info", "warn", "error"] }),
            );
        }
    }
    Ok(schema)
}

#[cfg(test)]
mod tests {
    use super::*;
    use kestrel_bus::msg::{ImuSample, ProcessStatus};

    #[test]
    fn imu_schema_shape() {
        let s = json_schema::<ImuSample>().unwrap();
        assert_eq!(s["title"], "kestrel.ImuSample");
        assert_eq!(s["type"], "object");
        assert_eq!(s["properties"]["publish_ns"]["type"], "integer");
        assert_eq!(s["properties"]["quaternion_wxyz"]["type"], "array");
        assert_eq!(
            s["properties"]["quaternion_wxyz"]["items"]["type"],
            "number"
        );
        assert_eq!(s["properties"]["quaternion_wxyz"]["maxItems"], 4);
        assert_eq!(
            s["properties"]["header"]["properties"]["stamp_ns"]["type"],
            "integer"
        );
        let mut req: Vec<&str> = s["required"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        req.sort_unstable();
        assert_eq!(
            req,
            vec![
                "angular_rate_rps",
                "fields_updated",
                "header",
                "magnetic_field_gauss",
                "publish_ns",
                "quaternion_wxyz",
                "reserved",
                "specific_force_mps2"
            ]
        );
    }

    #[test]
    fn status_text_is_a_string() {
        let s = json_schema::<ProcessStatus>().unwrap();
        assert_eq!(s["properties"]["last_error"]["type"], "string");
        assert_eq!(s["properties"]["achieved_rate_hz"]["type"], "number");
    }
}
