//! The emulated drives command by command (docs/protocols.md, Faulhaber, conformance: the test column).

use super::*;

const CPR: f64 = 85398.72;

fn config(n: u8) -> EmuConfig {
    EmuConfig {
        baud: 115200,
        nodes: (1..=n)
            .map(|a| EmuNode::new(a, a as usize - 1, CPR))
            .collect(),
        bandwidth_hz: 8.0,
        answer_mode: 2,
    }
}

fn bus(n: u8) -> DriveBus {
    DriveBus::new(&config(n))
}

/// The host sends `text`; what the drives answer at once.
fn say(b: &mut DriveBus, text: &str) -> String {
    let mut out = Vec::new();
    for &c in text.as_bytes() {
        b.push(c, &mut out);
    }
    String::from_utf8_lossy(&out).into_owned()
}

fn value(b: &mut DriveBus, query: &str) -> i64 {
    let a = say(b, query);
    a.trim()
        .parse()
        .unwrap_or_else(|_| panic!("{query:?} → {a:?}"))
}

/// Lets `secs` pass in 1 ms steps; what the drives sent on their own meanwhile.
fn run(b: &mut DriveBus, secs: f64) -> String {
    let mut out = Vec::new();
    for _ in 0..(secs * 1000.0).round() as usize {
        b.advance(1e-3, &mut out);
    }
    String::from_utf8_lossy(&out).into_owned()
}

#[test]
fn confirmations_follow_the_answer_mode_and_queries_always_answer() {
    let mut b = bus(1);
    assert_eq!(say(&mut b, "1EN\r"), "OK\r\n");
    assert_eq!(
        say(&mut b, "1ANSW1\r"),
        "",
        "confirmations off from ANSW1 on"
    );
    assert_eq!(say(&mut b, "1LA100\r"), "");
    assert_eq!(say(&mut b, "1TPOS\r"), "100\r\n");
    assert_eq!(say(&mut b, "1ANSW0\r"), "");
    assert_eq!(say(&mut b, "1LA200\r1TPOS\r"), "200\r\n");
    assert_eq!(
        say(&mut b, "1ANSW2\r"),
        "OK\r\n",
        "judged after it took effect"
    );
    assert_eq!(b.drive(1).unwrap().answer_mode, 2);
}

#[test]
fn unknown_commands_and_bad_values_are_refused_by_the_addressed_drive() {
    let mut b = bus(2);
    for (line, answer) in [
        ("1GU\r", "Unknown command"),
        ("1FOO\r", "Unknown command"),
        ("2LA\r", "Invalid parameter"),
        ("2LA1x\r", "Invalid parameter"),
        ("1EN5\r", "Invalid parameter"),
        ("1ANSW3\r", "Invalid parameter"),
        ("1APL2\r", "Invalid parameter"),
        ("1LL0\r", "Invalid parameter"),
        ("1BAUD1234\r", "Invalid parameter"),
        ("1NODEADR256\r", "Invalid parameter"),
        ("1HL256\r", "Invalid parameter"),
        ("1SP-1\r", "Invalid parameter"),
        ("1LA3000000000\r", "Invalid parameter"),
        ("1M\r", "Command not available"),
        ("1GOHOSEQ\r", "Command not available"),
    ] {
        assert_eq!(say(&mut b, line), format!("{answer}\r\n"), "{line:?}");
    }
    assert_eq!(say(&mut b, "7POS\r"), "", "no such node");
    assert_eq!(b.stats().unanswered, 1);
    say(&mut b, "1ANSW0\r");
    assert_eq!(
        say(&mut b, "1FOO\r"),
        "",
        "ANSW0: refusals are confirmations too"
    );
    assert_eq!(say(&mut b, "1M\r"), "");
    // Two drives refusing one broadcast at once: an unreadable line.
    assert_eq!(
        say(&mut b, "FOO\r"),
        "Unknown command\r\n",
        "drive 1 is in ANSW0: only drive 2 refuses"
    );
    say(&mut b, "1ANSW2\r");
    let garbled = say(&mut b, "FOO\r");
    assert!(garbled.starts_with('\u{fffd}'), "{garbled:?}");
    assert_eq!(b.stats().collisions, 1);
}

#[test]
fn ver_gtyp_gser_and_gnodeadr_say_what_the_drive_is() {
    let mut b = bus(2);
    assert_eq!(say(&mut b, "2VER\r"), format!("{FIRMWARE}\r\n"));
    assert_eq!(say(&mut b, "2GTYP\r"), format!("{DRIVE_TYPE}\r\n"));
    assert_eq!(value(&mut b, "2GSER\r"), 100_002);
    assert_eq!(value(&mut b, "2GNODEADR\r"), 2);
    say(&mut b, "ANSW0\r");
    assert_eq!(
        say(&mut b, "1GTYP\r"),
        format!("{DRIVE_TYPE}\r\n"),
        "in every mode"
    );
}

#[test]
fn load_and_broadcast_start_moves_the_shaft() {
    let mut b = bus(2);
    say(&mut b, "1ANSW0\r2ANSW0\r1EN\r2EN\r");
    assert_eq!(say(&mut b, "1LA8540\r2LA-17080\r"), "");
    run(&mut b, 0.5);
    assert_eq!(b.drive(1).unwrap().position, 0, "nothing moves before M");
    assert_eq!(say(&mut b, "M\r"), "", "a silent broadcast");
    run(&mut b, 2.0);
    let p = b.joint_positions();
    assert!((p[0].unwrap() - 0.1).abs() < 1e-3, "{p:?}");
    assert!((p[1].unwrap() + 0.2).abs() < 1e-3, "{p:?}");
    assert!((value(&mut b, "1POS\r") - 8540).abs() <= 5);
    assert_eq!(value(&mut b, "2TPOS\r"), -17080);
    assert_eq!(b.drive(2).unwrap().starts, 1);
}

#[test]
fn relative_targets_add_to_the_last_target() {
    let mut b = bus(1);
    say(&mut b, "1EN\r1LA1000\r");
    assert_eq!(say(&mut b, "1LR500\r"), "OK\r\n");
    assert_eq!(value(&mut b, "1TPOS\r"), 1500);
    say(&mut b, "1LR-2000\r");
    assert_eq!(value(&mut b, "1TPOS\r"), -500);
    assert_eq!(b.drive(1).unwrap().loads, 3);
}

#[test]
fn np_notifies_when_the_target_is_reached_in_answer_modes_1_and_2_only() {
    for (mode, confirmed, notified) in [(0, "", ""), (1, "", "p\r\n"), (2, "OK\r\n", "p\r\n")] {
        let mut b = bus(1);
        say(&mut b, "1EN\r");
        say(&mut b, &format!("1ANSW{mode}\r"));
        assert_eq!(say(&mut b, "1LR3000\r"), confirmed);
        assert_eq!(say(&mut b, "1NP\r"), confirmed, "ANSW{mode}");
        assert_eq!(
            run(&mut b, 0.2),
            "",
            "ANSW{mode}: not before the move started"
        );
        assert_eq!(say(&mut b, "1M\r"), confirmed);
        assert_eq!(run(&mut b, 1.0), notified, "ANSW{mode}");
        assert_eq!(run(&mut b, 0.5), "", "once");
        assert!((value(&mut b, "1POS\r") - 3000).abs() <= 10);
    }
}

#[test]
fn np_with_a_position_notifies_when_the_shaft_gets_there_and_npoff_disarms() {
    let mut b = bus(1);
    say(&mut b, "1EN\r1LA10000\r1NP4000\rM\r");
    let mut out = Vec::new();
    let mut at = None;
    for _ in 0..2000 {
        b.advance(1e-3, &mut out);
        if !out.is_empty() {
            at = Some(b.drive(1).unwrap().position);
            break;
        }
    }
    assert_eq!(out, b"p\r\n");
    let at = at.unwrap();
    assert!((4000..4400).contains(&at), "p came at {at}");
    say(&mut b, "1NP20000\r1NPOFF\r1LA30000\rM\r");
    assert_eq!(run(&mut b, 2.0), "", "disarmed");
}

#[test]
fn nv_notifies_when_the_speed_is_reached_and_nvoff_disarms() {
    let mut b = bus(1);
    say(&mut b, "1EN\r1NV300\r");
    assert_eq!(value(&mut b, "1GV\r"), 0);
    say(&mut b, "1V400\r");
    assert_eq!(value(&mut b, "1GV\r"), 400);
    assert_eq!(run(&mut b, 1.0), "v\r\n");
    assert!((value(&mut b, "1GN\r") - 400).abs() <= 5);
    say(&mut b, "1NV100\r1NVOFF\r1V0\r");
    assert_eq!(run(&mut b, 1.0), "", "disarmed");
}

#[test]
fn the_two_node_synchronous_move_gets_one_ok_and_one_p() {
    // The CCNY sequence (docs/protocols.md): LR on each node, NP on one, ANSW0 on the other, broadcast M.
    let mut b = bus(2);
    for n in [1, 2] {
        assert_eq!(say(&mut b, &format!("{n}ANSW2\r")), "OK\r\n");
        assert_eq!(say(&mut b, &format!("{n}EN\r")), "OK\r\n");
    }
    assert_eq!(say(&mut b, "1LR3000\r"), "OK\r\n");
    assert_eq!(say(&mut b, "2LR-2000\r"), "OK\r\n");
    assert_eq!(say(&mut b, "1NP\r"), "OK\r\n");
    assert_eq!(say(&mut b, "2ANSW0\r"), "");
    assert_eq!(say(&mut b, "M\r"), "OK\r\n", "only node 1 confirms");
    assert_eq!(run(&mut b, 1.0), "p\r\n");
    assert!((value(&mut b, "1POS\r") - 3000).abs() <= 10);
    assert!((value(&mut b, "2POS\r") + 2000).abs() <= 10);
    assert_eq!(b.stats().collisions, 0);
}

#[test]
fn two_notifications_at_once_collide() {
    let mut b = bus(2);
    say(&mut b, "ANSW1\rEN\rLR3000\rNP\rM\r");
    let out = run(&mut b, 1.0);
    assert!(out.starts_with('\u{fffd}'), "{out:?}");
    assert_eq!(b.stats().collisions, 1);
}

#[test]
fn ost_reports_position_attained_current_limit_overtemperature() {
    let mut b = bus(1);
    say(&mut b, "1EN\r");
    assert_eq!(value(&mut b, "1OST\r"), ost::POSITION_ATTAINED);
    say(&mut b, "1LA5000\rM\r");
    assert_eq!(value(&mut b, "1OST\r"), 0, "on its way");
    run(&mut b, 1.0);
    assert_eq!(value(&mut b, "1OST\r"), ost::POSITION_ATTAINED);
    b.inject(&Fault::CurrentLimit(1));
    assert_eq!(
        value(&mut b, "1OST\r"),
        ost::POSITION_ATTAINED | ost::CURRENT_LIMIT
    );
    b.inject(&Fault::CurrentNormal(1));
    b.inject(&Fault::Overtemperature(1));
    assert_eq!(
        value(&mut b, "1OST\r"),
        ost::POSITION_ATTAINED | ost::OVERTEMPERATURE
    );
}

#[test]
fn cst_reports_the_answer_mode_the_power_stage_and_the_limits() {
    let mut b = bus(1);
    assert_eq!(value(&mut b, "1CST\r"), cst::ASYNC | cst::CONFIRM);
    say(&mut b, "1EN\r1APL1\r");
    assert_eq!(
        value(&mut b, "1CST\r"),
        cst::ASYNC | cst::CONFIRM | cst::POWER | cst::LIMITS
    );
    say(&mut b, "1ANSW1\r");
    assert_eq!(
        value(&mut b, "1CST\r"),
        cst::ASYNC | cst::POWER | cst::LIMITS
    );
    say(&mut b, "1ANSW0\r1DI\r1APL0\r");
    assert_eq!(value(&mut b, "1CST\r"), 0);
    assert_eq!(value(&mut b, "1GST\r"), 0);
    say(&mut b, "1EN\r");
    assert_eq!(value(&mut b, "1GST\r"), GST_ENABLED);
}

#[test]
fn limits_clamp_targets_once_activated() {
    let mut b = bus(1);
    say(&mut b, "1LL1000\r1LL-800\r1EN\r");
    assert_eq!(value(&mut b, "1GPL\r"), 1000);
    assert_eq!(value(&mut b, "1GNL\r"), -800);
    say(&mut b, "1LA5000\r");
    assert_eq!(value(&mut b, "1TPOS\r"), 5000, "not active yet");
    say(&mut b, "1APL1\r1LA5000\r");
    assert_eq!(value(&mut b, "1TPOS\r"), 1000);
    say(&mut b, "1LR-9000\r");
    assert_eq!(value(&mut b, "1TPOS\r"), -800);
}

#[test]
fn speed_and_ramps_are_taken_and_read_back_and_velocity_mode_runs_at_sp() {
    let mut b = bus(1);
    say(&mut b, "1SP100\r1AC300\r1DEC200\r");
    assert_eq!(value(&mut b, "1GSP\r"), 100);
    assert_eq!(value(&mut b, "1GAC\r"), 300);
    assert_eq!(value(&mut b, "1GDEC\r"), 200);
    say(&mut b, "1EN\r1V100\r");
    run(&mut b, 1.0);
    // 100 rpm at the motor = 100/60 × 2048 counts/s ≈ 3413 counts in 1 s (less the spin-up).
    let pos = value(&mut b, "1POS\r");
    assert!(pos > 2500 && pos < 3500, "{pos}");
    assert!((value(&mut b, "1GN\r") - 100).abs() <= 5);
    say(&mut b, "1V0\r");
    run(&mut b, 1.0);
    assert_eq!(value(&mut b, "1GN\r"), 0);
}

#[test]
fn ho_moves_the_counters_zero_and_the_shaft_keeps_its_target() {
    let mut b = bus(1);
    say(&mut b, "1EN\r1LA2000\rM\r");
    run(&mut b, 1.0);
    let angle = b.drive(1).unwrap().angle;
    say(&mut b, "1HO500\r");
    assert!((value(&mut b, "1POS\r") - 500).abs() <= 2);
    assert!((value(&mut b, "1TPOS\r") - 500).abs() <= 12);
    say(&mut b, "1HO\r");
    assert!(value(&mut b, "1POS\r").abs() <= 2);
    run(&mut b, 0.5);
    assert!(
        (b.drive(1).unwrap().angle - angle).abs() < 1e-3,
        "did not move"
    );
}

#[test]
fn the_counter_reads_zero_where_the_drive_was_powered_up() {
    let mut cfg = config(2);
    cfg.nodes[0].initial_rad = 0.3;
    cfg.nodes[0].counter_zero_rad = 0.3;
    cfg.nodes[1].initial_rad = 0.3;
    let mut b = DriveBus::new(&cfg);
    assert_eq!(value(&mut b, "1POS\r"), 0, "an incremental encoder");
    assert_eq!(
        value(&mut b, "2POS\r"),
        (0.3 * CPR).round() as i64,
        "powered up at 0 and turned since"
    );
    assert!((b.joint_positions()[0].unwrap() - 0.3).abs() < 1e-12);
}

#[test]
fn homing_to_the_limit_switch_zeroes_the_counter_there_and_sends_p() {
    let mut cfg = config(1);
    cfg.nodes[0].limit_switch_rad = Some(-0.2);
    let mut b = DriveBus::new(&cfg);
    say(&mut b, "1SP7500\r1AC4170\r1DEC4170\r");
    assert_eq!(say(&mut b, "1HL1\r"), "OK\r\n");
    say(&mut b, "1EN\r");
    assert_eq!(say(&mut b, "1GOHOSEQ\r"), "OK\r\n");
    assert_ne!(value(&mut b, "1OST\r") & ost::HOMING, 0);
    assert_eq!(say(&mut b, "1M\r"), "Command not available\r\n");
    assert_eq!(run(&mut b, 3.0), "p\r\n");
    assert_eq!(value(&mut b, "1OST\r") & ost::HOMING, 0);
    // At 7500/8 rpm ≈ 0.37 rad/s, 0.2 rad take about half a second.
    let d = b.drive(1).unwrap();
    assert!((d.angle + 0.2).abs() < 2e-4, "stopped at the switch: {d:?}");
    assert!(value(&mut b, "1POS\r").abs() <= 10);
    assert_eq!(d.homings, 1);
    // From 0.1 rad above the switch, back down to it: the counter reads the distance.
    say(&mut b, "1LA8540\rM\r");
    run(&mut b, 1.0);
    assert!((value(&mut b, "1POS\r") - 8540).abs() <= 10);
}

#[test]
fn homing_to_the_index_stops_at_the_next_pulse_below() {
    let mut cfg = config(1);
    let rev = COUNTS_PER_MOTOR_REV / CPR;
    cfg.nodes[0].index_phase_rad = 0.01;
    cfg.nodes[0].initial_rad = 0.01 + 2.5 * rev;
    cfg.nodes[0].counter_zero_rad = cfg.nodes[0].initial_rad;
    let mut b = DriveBus::new(&cfg);
    say(&mut b, "1ANSW1\r1HL128\r1EN\r1GOHOSEQ\r");
    assert_eq!(run(&mut b, 3.0), "p\r\n");
    let d = b.drive(1).unwrap();
    assert!((d.angle - (0.01 + 2.0 * rev)).abs() < 1e-4, "{d:?}");
    assert!(d.position.abs() <= 10);
}

#[test]
fn a_baud_change_is_confirmed_at_the_old_rate_and_heard_once_the_host_follows() {
    let mut b = bus(2);
    let both = say(&mut b, "BAUD19200\r");
    assert!(
        both.starts_with('\u{fffd}'),
        "two confirmations at once: {both:?}"
    );
    assert_eq!(b.stats().collisions, 1);
    assert_eq!(say(&mut b, "1POS\r"), "", "the host is still at 115200");
    b.set_host_baud(19200);
    assert_eq!(value(&mut b, "1POS\r"), 0, "host and drives both at 19200");
    assert_eq!(b.drive(2).unwrap().baud, 19200);
    // One drive switched alone: the host cannot hear it, nor it the host; its `p` arrives as noise.
    assert_eq!(say(&mut b, "2BAUD9600\r"), "OK\r\n");
    assert_eq!(say(&mut b, "2POS\r"), "");
    assert_eq!(say(&mut b, "1POS\r"), "0\r\n");
    b.set_host_baud(9600);
    say(&mut b, "2ANSW1\r2EN\r2LR100\r2NP\r2M\r");
    b.set_host_baud(19200);
    assert_eq!(run(&mut b, 0.5).as_bytes(), [0xEF, 0xBF, 0xBD].repeat(3));
}

#[test]
fn nodeadr_and_save_keep_the_address_over_a_power_cycle_and_unsaved_settings_do_not() {
    let mut b = bus(1);
    assert_eq!(say(&mut b, "1NODEADR5\r"), "OK\r\n");
    assert_eq!(value(&mut b, "5GNODEADR\r"), 5);
    assert_eq!(say(&mut b, "1POS\r"), "", "it answers to 5 now");
    assert_eq!(say(&mut b, "5SAVE\r"), "EEPROM writing done\r\n");
    say(&mut b, "5SP1234\r5ANSW0\r");
    assert_eq!(
        say(&mut b, "5EEPSAV\r"),
        "EEPROM writing done\r\n",
        "in ANSW0 too"
    );
    say(&mut b, "5ANSW2\r5SP999\r");
    b.inject(&Fault::PowerCycle(5));
    let d = b.drive(5).unwrap();
    assert_eq!((d.address, d.answer_mode, d.eeprom_writes), (5, 0, 2));
    assert_eq!(value(&mut b, "5GSP\r"), 1234);
}

#[test]
fn a_power_cycle_forgets_ram_settings_and_position() {
    let mut b = bus(1);
    say(
        &mut b,
        "1LL5000\r1LL-5000\r1APL1\r1EN\r1LA4000\rM\r1ANSW0\r",
    );
    run(&mut b, 1.0);
    let angle = b.drive(1).unwrap().angle;
    b.inject(&Fault::PowerCycle(1));
    let d = b.drive(1).unwrap();
    assert!(!d.enabled);
    assert!(!d.limits_on);
    assert_eq!(d.answer_mode, 2, "the power-on answer mode");
    assert_eq!(d.power_cycles, 1);
    assert_eq!(say(&mut b, "1POS\r"), "0\r\n");
    assert_eq!(say(&mut b, "1TPOS\r"), "0\r\n");
    assert_eq!(value(&mut b, "1CST\r"), cst::ASYNC | cst::CONFIRM);
    assert_eq!(say(&mut b, "1M\r"), "Command not available\r\n");
    run(&mut b, 0.5);
    assert!(
        (b.drive(1).unwrap().angle - angle).abs() < 1e-9,
        "the shaft stays"
    );
}

#[test]
fn an_overheated_drive_refuses_to_enable_or_move_and_queries_still_answer() {
    let mut b = bus(1);
    say(&mut b, "1EN\r");
    b.inject(&Fault::Overtemperature(1));
    assert!(!b.drive(1).unwrap().enabled);
    assert_eq!(say(&mut b, "1EN\r"), "Overtemperature - drive disabled\r\n");
    assert_eq!(say(&mut b, "1M\r"), "Overtemperature - drive disabled\r\n");
    assert_eq!(
        say(&mut b, "1V10\r"),
        "Overtemperature - drive disabled\r\n"
    );
    assert_eq!(say(&mut b, "1LA5\r"), "OK\r\n", "loading moves nothing");
    assert_eq!(say(&mut b, "1POS\r"), "0\r\n");
    say(&mut b, "1ANSW0\r");
    assert_eq!(say(&mut b, "1EN\r"), "", "ANSW0: refusals are not sent");
    b.inject(&Fault::Cool(1));
    assert_eq!(value(&mut b, "1OST\r") & ost::OVERTEMPERATURE, 0);
    assert!(!b.drive(1).unwrap().enabled, "stays disabled until EN");
    say(&mut b, "1EN\r");
    assert!(b.drive(1).unwrap().enabled);
}

#[test]
fn a_silent_drive_executes_but_does_not_answer() {
    let mut b = bus(1);
    b.inject(&Fault::Silence(1));
    assert_eq!(say(&mut b, "1EN\r1POS\r"), "");
    assert!(b.drive(1).unwrap().enabled);
    b.inject(&Fault::Answer(1));
    assert_eq!(say(&mut b, "1POS\r"), "0\r\n");
}

#[test]
fn a_lost_target_is_lost_without_a_word_and_only_the_next_one_to_that_drive() {
    let mut b = bus(2);
    b.inject(&Fault::LoseTarget(1));
    // Other commands, other drives' targets and broadcasts pass; the next target addressed to drive 1 is
    // lost, unconfirmed even in answer mode 2.
    assert_eq!(say(&mut b, "1POS\r"), "0\r\n");
    assert_eq!(say(&mut b, "2LA50\r"), "OK\r\n");
    say(&mut b, "1ANSW0\r2ANSW0\r");
    say(&mut b, "LA7\r");
    assert_eq!(say(&mut b, "1LA100\r"), "");
    assert_eq!(value(&mut b, "1TPOS\r"), 7, "LA100 never reached drive 1");
    assert_eq!(
        value(&mut b, "2TPOS\r"),
        7,
        "the broadcast LA7 came after 2LA50"
    );
    say(&mut b, "1LA100\r");
    assert_eq!(value(&mut b, "1TPOS\r"), 100);
    assert_eq!(b.stats().targets_lost, 1);
}
