use super::*;

#[test]
fn sequencer_offsets_map_to_entries() {
    assert_eq!(sequencer_slot(regs::sequencer_word(0, 0)), Some((0, 0)));
    assert_eq!(sequencer_slot(regs::sequencer_word(1023, 1)), Some((1023, 1)));
    assert_eq!(sequencer_slot(regs::sequencer_word(1024, 0)), None);
    assert_eq!(sequencer_slot(regs::FRAMES_DROPPED), None);
}

#[test]
fn clock_converts_exactly_and_caps() {
    let now = Instant::now();
    let mut clock = BoardClock { ticks_per_s: 1_228_800_000, anchor_ticks: 0, anchor_wall: now, cap_ticks: None };
    assert_eq!(clock.ns(122_880_000), 100_000_000);
    assert_eq!(clock.ns(3 * 122_880_000), 300_000_000);
    let later = now + Duration::from_millis(10);
    assert_eq!(clock.ticks(later), 12_288_000);
    clock.cap_ticks = Some(1000);
    assert_eq!(clock.ticks(later), 1000);
    assert_eq!(clock.wall_at(12_288_000), later);
}
