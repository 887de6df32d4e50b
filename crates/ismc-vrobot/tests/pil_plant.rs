//! The PIL plant's exchange with the MCU, message by message: what it reports (status, faults,
//! probes answered, the configuration it sent) and how it names a `Boot` or `Ready` out of
//! order. Expected values are the ones the test sends (the docs of `PilPlant`'s accessors say
//! each one reports what the MCU last sent) and the configuration the in-process virtual
//! robot's firmware runs with (`PilPlant::new`'s doc).

use firmware_bridge::pil::{self, Drive, Msg, PIL_VERSION};
use ismc_proto::SCHEMA_HASH;
use ismc_sim::{PlantConfig, Scenario};
use ismc_vrobot::{PilPhase, PilPlant, PilPlantError, VirtualRobot, VirtualRobotOptions};

mod common;

fn scenario() -> Scenario {
    common::dc_scenario(PlantConfig::default(), 0.0)
}

fn wire(msgs: &[Msg]) -> Vec<u8> {
    let mut out = Vec::new();
    for m in msgs {
        let mut buf = [0u8; pil::MAX_WIRE_LEN];
        let n = pil::encode(m, &mut buf).unwrap();
        out.extend_from_slice(&buf[..n]);
    }
    out
}

fn boot() -> Msg {
    Msg::Boot {
        version: PIL_VERSION,
        schema_hash: SCHEMA_HASH,
    }
}

/// Feed `msgs` as the MCU's bytes; the plant's answer.
fn feed(plant: &mut PilPlant, msgs: &[Msg]) -> Result<Vec<u8>, PilPlantError> {
    let mut tx = Vec::new();
    plant.feed(&wire(msgs), &mut tx)?;
    Ok(tx)
}

fn decode(bytes: &[u8]) -> Vec<Msg> {
    let mut dec = pil::Decoder::new();
    bytes
        .iter()
        .filter_map(|&b| dec.push(b))
        .map(|r| r.unwrap())
        .collect()
}

/// A plant through the Boot/Config/Ready exchange.
fn ready_plant() -> PilPlant {
    let mut plant = PilPlant::new(&scenario(), VirtualRobotOptions::default()).unwrap();
    feed(&mut plant, &[boot(), Msg::Ready]).unwrap();
    assert_eq!(plant.phase(), PilPhase::Ready);
    plant
}

#[test]
fn the_configuration_reported_is_the_one_sent_and_the_virtual_robots() {
    let opts = VirtualRobotOptions::default();
    let mut plant = PilPlant::new(&scenario(), opts).unwrap();
    let sent = decode(&feed(&mut plant, &[boot()]).unwrap());
    let [Msg::Config(cfg)] = sent.as_slice() else {
        panic!("{sent:?}");
    };
    assert_eq!(plant.config(), cfg);
    let vr = VirtualRobot::new(&scenario(), opts).unwrap();
    assert_eq!(plant.config(), vr.firmware().config());
}

#[test]
fn every_ready_after_the_configuration_answers_a_probe() {
    let mut plant = ready_plant();
    assert_eq!(plant.probes_answered(), 0);
    for want in 1..=3 {
        let mut probe = Vec::new();
        plant.probe(&mut probe);
        assert_eq!(decode(&probe), vec![Msg::Probe]);
        feed(&mut plant, &[Msg::Ready]).unwrap();
        assert_eq!(plant.probes_answered(), want);
    }
}

#[test]
fn status_and_faults_are_those_of_the_last_drive() {
    let mut plant = ready_plant();
    assert!(plant.go(&mut Vec::new()));
    for (status, faults) in [(0x0123u16, 0x0042u16), (0x0204, 0x0006), (0x8001, 0x0100)] {
        let d = Drive {
            status,
            faults,
            ..Drive::default()
        };
        let answer = decode(&feed(&mut plant, &[Msg::Drive(d)]).unwrap());
        assert!(matches!(answer.as_slice(), [Msg::Sample(_)]), "{answer:?}");
        assert_eq!((plant.status(), plant.faults()), (status, faults));
    }
}

#[test]
fn a_boot_or_ready_out_of_order_is_named_in_the_error() {
    let sc = scenario();
    let opts = VirtualRobotOptions::default();
    // Ready before the Boot
    let mut plant = PilPlant::new(&sc, opts).unwrap();
    let e = feed(&mut plant, &[Msg::Ready]).unwrap_err();
    assert_eq!(e, PilPlantError::Unexpected("Ready", PilPhase::Boot));
    // a second Boot while configuring
    let mut plant = PilPlant::new(&sc, opts).unwrap();
    let e = feed(&mut plant, &[boot(), boot()]).unwrap_err();
    assert_eq!(e, PilPlantError::Unexpected("Boot", PilPhase::Configuring));
    assert!(
        e.to_string().contains("sent Boot in phase Configuring"),
        "{e}"
    );
    // a Boot once running
    let mut plant = ready_plant();
    assert!(plant.go(&mut Vec::new()));
    let e = feed(&mut plant, &[boot()]).unwrap_err();
    assert_eq!(e, PilPlantError::Unexpected("Boot", PilPhase::Running));
}
