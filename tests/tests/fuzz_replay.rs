//! The fuzz targets' inputs replayed on the stable toolchain: the checked-in seed corpus
//! (`fuzz/corpus/<target>/`, which must match [`fahex_e2e::fuzzing::seeds`]; set
//! `FAHEX_WRITE_FUZZ_CORPUS=1` to rewrite it) and every input a fuzzer found to fail
//! (`fuzz/regressions/<target>/`), each through the same target body as `cargo fuzz run`.

use std::path::{Path, PathBuf};

use fahex_e2e::fuzzing::{seeds, target, TARGETS};

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz")
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|r| r.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    v.retain(|p| p.is_file());
    v.sort();
    v
}

#[test]
fn the_seed_corpus_is_checked_in_and_every_seed_passes_its_target() {
    let write = std::env::var_os("FAHEX_WRITE_FUZZ_CORPUS").is_some();
    let all = seeds();
    for (name, _) in TARGETS {
        assert!(
            all.iter().any(|(t, _, _)| t == name),
            "no seed for the target {name}"
        );
    }
    for (t, file, bytes) in &all {
        let path = fuzz_dir().join("corpus").join(t).join(file);
        if write {
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(&path, bytes).unwrap();
        }
        let on_disk = std::fs::read(&path).unwrap_or_else(|e| {
            panic!(
                "{}: {e} (FAHEX_WRITE_FUZZ_CORPUS=1 writes it)",
                path.display()
            )
        });
        assert!(
            &on_disk == bytes,
            "{} is stale (FAHEX_WRITE_FUZZ_CORPUS=1 rewrites it)",
            path.display()
        );
        assert!(bytes.len() < 8192, "{} is not small", path.display());
        target(t).unwrap()(bytes);
    }
}

#[test]
fn every_input_a_fuzzer_found_passes_its_target_now() {
    let mut n = 0;
    for (name, f) in TARGETS {
        for p in files(&fuzz_dir().join("regressions").join(name)) {
            let bytes = std::fs::read(&p).unwrap();
            eprintln!("{}", p.display());
            f(&bytes);
            n += 1;
        }
    }
    eprintln!("{n} regression inputs replayed");
}

/// The signed seeds of `fw_gcs` reach the code behind the signature check (a positive
/// control: without it the fuzzer would only ever see rejections), and one flipped bit of a
/// signature does not.
#[test]
fn the_signed_seeds_pass_the_firmware_signature_check_and_a_flipped_bit_does_not() {
    use fahex_e2e::fuzzing::{signed_frame, GCS_KEY};
    use fahex_firmware::mav::frame::{FrameCheck, FrameParser, RxCounters, SenderFilter};
    use mavlink::dialects::common::{MavMessage, HEARTBEAT_DATA};
    use mavlink::MavHeader;

    let check = FrameCheck::new(SenderFilter::Systems(vec![255]), Some(GCS_KEY), 0);
    let counters = RxCounters::default();
    let mut p = FrameParser::new();
    let mut n = 0;
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
    for k in 0..3u8 {
        let h = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: k,
        };
        let mut f = signed_frame(&GCS_KEY, h, 0, &hb);
        if k == 2 {
            let last = f.len() - 1;
            f[last] ^= 1;
        }
        p.push_datagram(&f, &check, &counters, &mut |d| {
            assert!(d.signed);
            n += 1;
        });
    }
    let s = counters.snapshot();
    assert_eq!((n, s.accepted, s.bad_signature), (2, 2, 1), "{s:?}");
    // The same frame again is a replay.
    let h = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 1,
    };
    p.push_datagram(
        &signed_frame(&GCS_KEY, h, 0, &hb),
        &check,
        &counters,
        &mut |_| n += 1,
    );
    assert_eq!((n, counters.snapshot().bad_signature), (2, 2));
}
