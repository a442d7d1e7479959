//! The wire layout of every payload, pinned: size, alignment, each field's offset and size,
//! and the iceoryx2 type name. A mirror of these structs in another language (a Python
//! `ctypes.Structure`, a C header) reads the same bytes only while all of this holds, so a
//! change here must be deliberate: bump the payload's `type_name` version and update this
//! table and the mirror together.
//!
//! The Python mirror is `python/kairos_tap.py` (its `ctypes.Structure`s): every field it
//! declares is pinned here, and [`the_python_mirror_declares_these_fields`] reads its
//! `_fields_` and type names and compares them with this table, so neither side can drift
//! alone.

use std::mem::{align_of, offset_of, size_of};

use iceoryx2::prelude::ZeroCopySend;
use kairos_core::{MAX_M, MAX_N};
use kairos_link::payload::{Command, PlantState, Sample, Schedule, Tick, WorldInput, WorldState};

/// The size of the field that `get` borrows, without a value of `T`.
fn field_size<T, F>(_get: fn(&T) -> &F) -> usize {
    size_of::<F>()
}

/// (name, offset, size) of a field of `$t`.
macro_rules! field {
    ($t:ty, $f:ident) => {
        (stringify!($f), offset_of!($t, $f), field_size::<$t, _>(|v| &v.$f))
    };
}

/// The type name iceoryx2 matches publishers and subscribers by.
fn type_name<T: ZeroCopySend>() -> &'static str {
    // SAFETY: only reads the name the derive generated; the layout it promises is what this
    // file checks.
    unsafe { <T as ZeroCopySend>::type_name() }
}

/// `fields` are exactly `want`, they tile the struct with no implicit padding (a mirror must
/// spell out every byte), and the struct is `size` bytes aligned to 8.
fn check(what: &str, fields: &[(&str, usize, usize)], want: &[(&str, usize, usize)], size: usize, align: usize) {
    assert_eq!(fields, want, "{what}: fields (name, offset, size)");
    let mut end = 0;
    for &(name, off, len) in fields {
        assert_eq!(off, end, "{what}.{name}: implicit padding before it");
        end = off + len;
    }
    assert_eq!(end, size, "{what}: implicit padding at the end");
    assert_eq!(align, 8, "{what}: alignment");
}

/// The `_fields_` of `class <name>(ctypes.Structure)` in python/`file` as (name, size), and
/// the name its `type_name()` returns.
fn python_fields_in(file: &str, class: &str) -> (Vec<(String, usize)>, Option<String>) {
    let path = format!("{}/../python/{file}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).expect("the python mirror");
    let head = format!("class {class}(ctypes.Structure):");
    let body = text.split(&head).nth(1).expect("the class in python/kairos_tap.py");
    let body = body.split("\nclass ").next().unwrap_or(body);
    let mut fields = Vec::new();
    for line in body.lines().map(str::trim).filter(|l| l.starts_with("(\"")) {
        let name = line[2..].split('"').next().unwrap_or_default().to_string();
        let ty = line.split("ctypes.").nth(1).unwrap_or_default();
        let base = match ty.split([' ', ')']).next().unwrap_or_default() {
            "c_uint64" | "c_double" => 8,
            "c_uint32" => 4,
            other => panic!("{class}.{name}: ctypes.{other} is not a type of the wire"),
        };
        let count = match ty.split(" * ").nth(1).map(|c| c.trim_end_matches([')', ','])) {
            None => 1,
            Some("MAX_N") => MAX_N,
            Some("MAX_M") => MAX_M,
            Some("MAX_MOMENTS") => kairos_core::integrate::MAX_MOMENTS,
            Some(other) => panic!("{class}.{name}: array length {other}"),
        };
        fields.push((name, base * count));
    }
    let type_name = body
        .split("return \"")
        .nth(1)
        .and_then(|t| t.split('"').next())
        .map(str::to_string);
    (fields, type_name)
}

/// The Python mirror of `class` declares exactly `want`'s fields (names, sizes, in order; the
/// offsets follow, since neither side has padding) and the same type name.
fn python_mirror(class: &str, want: &[(&str, usize, usize)], name: &str) {
    python_mirror_in("kairos_tap.py", class, want, name)
}

/// The same, of python/`file`.
fn python_mirror_in(file: &str, class: &str, want: &[(&str, usize, usize)], name: &str) {
    let (fields, type_name) = python_fields_in(file, class);
    let want: Vec<(String, usize)> = want.iter().map(|(n, _, s)| (n.to_string(), *s)).collect();
    assert_eq!(fields, want, "python/{file} {class}: fields (name, size)");
    assert_eq!(type_name.as_deref(), Some(name), "python/{file} {class}: type_name()");
}

#[test]
fn the_python_mirror_declares_these_fields() {
    // The mirror's own bounds are the Rust ones.
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../python/kairos_tap.py");
    let text = std::fs::read_to_string(path).expect("python/kairos_tap.py");
    assert!(
        text.contains(&format!("\nMAX_N = {MAX_N}\n")),
        "python/kairos_tap.py MAX_N"
    );
    assert!(
        text.contains(&format!("\nMAX_M = {MAX_M}\n")),
        "python/kairos_tap.py MAX_M"
    );
    assert_eq!(kairos_core::integrate::MAX_MOMENTS, MAX_N + MAX_N * (MAX_N + 1) / 2);
    assert!(
        text.contains("\nMAX_MOMENTS = MAX_N + MAX_N * (MAX_N + 1) // 2\n"),
        "python/kairos_tap.py MAX_MOMENTS"
    );
    // Each struct's fields are compared in its own test below (python_mirror); the tick
    // (virtual clock only) is not mirrored.
    assert!(!text.contains("class Tick("), "a Tick mirror would need its check here");
}

#[test]
fn the_array_bounds_the_payloads_are_built_on() {
    assert_eq!((MAX_N, MAX_M), (16, 4));
}

#[test]
fn sample_layout() {
    let f = [
        field!(Sample, seq),
        field!(Sample, step),
        field!(Sample, t_s),
        field!(Sample, x),
        field!(Sample, n),
        field!(Sample, flags),
        field!(Sample, t_wake_ns),
        field!(Sample, t_pub_ns),
        field!(Sample, cost),
        field!(Sample, moments),
    ];
    let want = [
        ("seq", 0, 8),
        ("step", 8, 8),
        ("t_s", 16, 8),
        ("x", 24, 128),
        ("n", 152, 4),
        ("flags", 156, 4),
        ("t_wake_ns", 160, 8),
        ("t_pub_ns", 168, 8),
        ("cost", 176, 8),
        ("moments", 184, 1216),
    ];
    check("Sample", &f, &want, size_of::<Sample>(), align_of::<Sample>());
    python_mirror("Sample", &want, type_name::<Sample>());
    assert_eq!(size_of::<Sample>(), 1400);
    assert_eq!(type_name::<Sample>(), "kairos.sample.v3");
}

#[test]
fn command_layout() {
    let f = [
        field!(Command, seq),
        field!(Command, step),
        field!(Command, interval_steps),
        field!(Command, next_t_s),
        field!(Command, u),
        field!(Command, m),
        field!(Command, refusal),
        field!(Command, t_sample_pub_ns),
        field!(Command, t_pub_ns),
        field!(Command, wait),
        field!(Command, flags),
    ];
    let want = [
        ("seq", 0, 8),
        ("step", 8, 8),
        ("interval_steps", 16, 8),
        ("next_t_s", 24, 8),
        ("u", 32, 32),
        ("m", 64, 4),
        ("refusal", 68, 4),
        ("t_sample_pub_ns", 72, 8),
        ("t_pub_ns", 80, 8),
        ("wait", 88, 4),
        ("flags", 92, 4),
    ];
    check("Command", &f, &want, size_of::<Command>(), align_of::<Command>());
    python_mirror("Command", &want, type_name::<Command>());
    assert_eq!(size_of::<Command>(), 96);
    assert_eq!(type_name::<Command>(), "kairos.command.v2");
}

#[test]
fn schedule_layout() {
    let f = [
        field!(Schedule, seq),
        field!(Schedule, next_step),
        field!(Schedule, next_t_s),
        field!(Schedule, u),
        field!(Schedule, m),
        field!(Schedule, flags),
        field!(Schedule, t_pub_ns),
    ];
    let u_end = 24 + 8 * MAX_M;
    let want = [
        ("seq", 0, 8),
        ("next_step", 8, 8),
        ("next_t_s", 16, 8),
        ("u", 24, 8 * MAX_M),
        ("m", u_end, 4),
        ("flags", u_end + 4, 4),
        ("t_pub_ns", u_end + 8, 8),
    ];
    check("Schedule", &f, &want, size_of::<Schedule>(), align_of::<Schedule>());
    python_mirror("Schedule", &want, type_name::<Schedule>());
    assert_eq!(size_of::<Schedule>(), 72);
    assert_eq!(type_name::<Schedule>(), "kairos.schedule.v2");
}

#[test]
fn plant_state_layout() {
    let f = [
        field!(PlantState, seq),
        field!(PlantState, step),
        field!(PlantState, x),
        field!(PlantState, n),
        field!(PlantState, flags),
        field!(PlantState, cost),
        field!(PlantState, epoch_ns),
        field!(PlantState, t_pub_ns),
        field!(PlantState, moments),
    ];
    let want = [
        ("seq", 0, 8),
        ("step", 8, 8),
        ("x", 16, 128),
        ("n", 144, 4),
        ("flags", 148, 4),
        ("cost", 152, 8),
        ("epoch_ns", 160, 8),
        ("t_pub_ns", 168, 8),
        ("moments", 176, 1216),
    ];
    check(
        "PlantState",
        &f,
        &want,
        size_of::<PlantState>(),
        align_of::<PlantState>(),
    );
    python_mirror("PlantState", &want, type_name::<PlantState>());
    assert_eq!(size_of::<PlantState>(), 1392);
    assert_eq!(type_name::<PlantState>(), "kairos.plant.v3");
}

#[test]
fn tick_layout() {
    let f = [field!(Tick, seq), field!(Tick, to_step), field!(Tick, after_command)];
    let want = [("seq", 0, 8), ("to_step", 8, 8), ("after_command", 16, 8)];
    check("Tick", &f, &want, size_of::<Tick>(), align_of::<Tick>());
    assert_eq!(size_of::<Tick>(), 24);
    assert_eq!(type_name::<Tick>(), "kairos.clock.v1");
}

/// The world protocol's payloads (link/src/world.rs, docs/world.md), mirrored by
/// python/kairos_world.py.
#[test]
fn world_input_layout() {
    let f = [
        field!(WorldInput, seq),
        field!(WorldInput, to_step),
        field!(WorldInput, dt),
        field!(WorldInput, u),
        field!(WorldInput, m),
        field!(WorldInput, flags),
        field!(WorldInput, t_pub_ns),
        field!(WorldInput, speed),
        field!(WorldInput, due_ns),
    ];
    let want = [
        ("seq", 0, 8),
        ("to_step", 8, 8),
        ("dt", 16, 8),
        ("u", 24, 8 * MAX_M),
        ("m", 56, 4),
        ("flags", 60, 4),
        ("t_pub_ns", 64, 8),
        ("speed", 72, 8),
        ("due_ns", 80, 8),
    ];
    check(
        "WorldInput",
        &f,
        &want,
        size_of::<WorldInput>(),
        align_of::<WorldInput>(),
    );
    python_mirror_in("kairos_world.py", "WorldInput", &want, type_name::<WorldInput>());
    assert_eq!(size_of::<WorldInput>(), 88);
    assert_eq!(type_name::<WorldInput>(), "kairos.world_input.v2");
}

#[test]
fn world_state_layout() {
    let f = [
        field!(WorldState, seq),
        field!(WorldState, inputs_read),
        field!(WorldState, input_seq),
        field!(WorldState, step),
        field!(WorldState, x),
        field!(WorldState, n),
        field!(WorldState, m),
        field!(WorldState, dt),
        field!(WorldState, applied_ns),
        field!(WorldState, t_pub_ns),
    ];
    let want = [
        ("seq", 0, 8),
        ("inputs_read", 8, 8),
        ("input_seq", 16, 8),
        ("step", 24, 8),
        ("x", 32, 8 * MAX_N),
        ("n", 160, 4),
        ("m", 164, 4),
        ("dt", 168, 8),
        ("applied_ns", 176, 8),
        ("t_pub_ns", 184, 8),
    ];
    check(
        "WorldState",
        &f,
        &want,
        size_of::<WorldState>(),
        align_of::<WorldState>(),
    );
    python_mirror_in("kairos_world.py", "WorldState", &want, type_name::<WorldState>());
    assert_eq!(size_of::<WorldState>(), 192);
    assert_eq!(type_name::<WorldState>(), "kairos.world_state.v1");
}
