//! Property tests of the WebSocket protocol's parser (proptest): whatever a client sends, the
//! parser answers without panicking, with a message or an error that says something; what it
//! accepts is finite; the client's id comes back; numbers JSON cannot hold are named as such.

use fame::serve::protocol::{ClientMessage, MESSAGE_TYPES, parse};
use proptest::prelude::*;
use serde_json::{Value, json};

/// Any JSON value, nested a few levels, with the numbers a hostile client would pick.
fn json_value() -> impl Strategy<Value = Value> {
    let number = prop_oneof![
        any::<f64>().prop_filter("JSON numbers are finite", |v| v.is_finite()).prop_map(|v| json!(v)),
        any::<i64>().prop_map(|v| json!(v)),
        Just(json!(1e308)),
        Just(json!(-0.0)),
    ];
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        number,
        ".{0,40}".prop_map(Value::String),
        prop::sample::select(vec!["left", "right", "both", "C1", "nominal", "NaN", "Infinity"]).prop_map(|s| json!(s)),
    ];
    leaf.prop_recursive(4, 64, 8, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..6).prop_map(Value::Array),
            prop::collection::btree_map(
                prop::sample::select(vec![
                    "type",
                    "hand",
                    "hands",
                    "force",
                    "position",
                    "value",
                    "velocity",
                    "q",
                    "name",
                    "ticks",
                    "mass_kg",
                    "enabled",
                    "preset",
                    "clear_forces",
                    "directions",
                    "max_force",
                    "action",
                    "id",
                    "x",
                ])
                .prop_map(str::to_string),
                inner,
                0..6
            )
            .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    })
}

/// Every number in an accepted message is finite: its debug form, strings taken out, spells no
/// NaN or inf (the parser's contract, checked from the outside).
fn all_finite(message: &ClientMessage) -> bool {
    let text = format!("{message:?}");
    let (mut outside, mut in_string, mut escaped) = (String::new(), false, false);
    for c in text.chars() {
        match (in_string, escaped, c) {
            (true, false, '\\') => escaped = true,
            (true, true, _) => escaped = false,
            (_, false, '"') => in_string = !in_string,
            (false, _, c) => outside.push(c),
            _ => {}
        }
    }
    !outside.contains("NaN") && !outside.contains("inf")
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    /// Arbitrary text: never a panic; an error always says something.
    #[test]
    fn any_text_gets_an_answer(text in ".{0,300}") {
        if let Err((_, why)) = parse(&text) {
            prop_assert!(!why.is_empty());
        }
    }

    /// A known type with arbitrary fields: accepted only when it fits, finite, with the id back;
    /// otherwise an error that names the type or the field.
    #[test]
    fn a_known_type_with_any_fields(
        kind in prop::sample::select(MESSAGE_TYPES.to_vec()),
        fields in prop::collection::btree_map(
            prop::sample::select(vec!["hand", "force", "position", "value", "name", "enabled", "ticks", "action", "q"]),
            json_value(),
            0..4,
        ),
        id in prop_oneof![Just(None), any::<u32>().prop_map(|v| Some(json!(v))), ".{0,8}".prop_map(|s| Some(json!(s)))],
    ) {
        let mut object: serde_json::Map<String, Value> = fields.into_iter().map(|(k, v)| (k.to_string(), v)).collect();
        object.insert("type".into(), json!(kind));
        if let Some(id) = &id {
            object.insert("id".into(), id.clone());
        }
        let text = Value::Object(object).to_string();
        match parse(&text) {
            Ok(request) => {
                prop_assert_eq!(request.id, id);
                prop_assert!(all_finite(&request.message), "{:?}", request.message);
            }
            Err((returned_id, why)) => {
                prop_assert!(!why.is_empty());
                prop_assert_eq!(returned_id, id, "the id comes back with the error: {}", why);
            }
        }
    }

    /// Any JSON at all (arrays, nesting, wrong types): an answer, never a panic.
    #[test]
    fn any_json_gets_an_answer(value in json_value()) {
        if let Err((_, why)) = parse(&value.to_string()) {
            prop_assert!(!why.is_empty());
        }
    }

    /// A force with any finite components parses to exactly those components.
    #[test]
    fn a_finite_force_parses_exactly(f in prop::array::uniform3(-1e300f64..1e300)) {
        let text = json!({"type": "force", "hand": "right", "force": f}).to_string();
        let request = parse(&text).expect("a well-formed force");
        match request.message {
            ClientMessage::Force { force, .. } => prop_assert_eq!(force, f),
            other => prop_assert!(false, "parsed as {:?}", other),
        }
    }

    /// A number too large for f64 anywhere is refused as not finite, whatever the field.
    #[test]
    fn numbers_beyond_f64_are_named(field in prop::sample::select(vec!["value", "force", "position", "ticks"]), exponent in 309u32..2000) {
        let text = format!(r#"{{"type":"base_height","{field}":1e{exponent}}}"#);
        let (_, why) = parse(&text).expect_err("refused");
        prop_assert!(why.contains("finite"), "{}", why);
    }
}

/// The finiteness check above can fail: a NaN outside a string is seen, one inside is not.
#[test]
fn the_finiteness_check_sees_nan_outside_strings() {
    assert!(!all_finite(&ClientMessage::BaseHeight { value: f64::NAN }));
    assert!(!all_finite(&ClientMessage::BaseHeight { value: f64::INFINITY }));
    assert!(all_finite(&ClientMessage::Preset { name: "NaN \"inf\"".into() }));
    assert!(all_finite(&ClientMessage::BaseHeight { value: 0.9 }));
}
