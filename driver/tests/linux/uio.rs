use std::io::{Read, Write};
use std::time::{Duration, Instant};

use rascene_driver::linux::{find_uio_device, page_size, LinuxBackendError, UioInterrupt, UioMap};
use rascene_driver::{Interrupt, RegisterBlock};

use crate::emulation::{read_word_at, write_word_at, EmulatedTree};

fn three_devices() -> EmulatedTree {
    let tree = EmulatedTree::new();
    tree.add_uio(0, "axi-gpio", &[0x1000]);
    tree.add_uio(1, "rascene-dma", &[0x1000]);
    tree.add_uio(2, "rascene-core", &[0x4000, 0x2000]);
    tree
}

#[test]
fn devices_are_found_by_name_with_their_maps() {
    let tree = three_devices();
    let core = find_uio_device(&tree.uio_root, &tree.dev_root, "rascene-core").unwrap();
    assert_eq!(core.index, 2);
    assert_eq!(core.node, tree.dev_root.join("uio2"));
    assert_eq!(core.sysfs_dir, tree.uio_root.join("uio2"));
    assert_eq!(
        core.maps,
        vec![
            UioMap { index: 0, size: 0x4000, phys_addr: Some(0xA000_0000) },
            UioMap { index: 1, size: 0x2000, phys_addr: Some(0xA010_0000) },
        ]
    );
    let dma = find_uio_device(&tree.uio_root, &tree.dev_root, "rascene-dma").unwrap();
    assert_eq!((dma.index, dma.maps.len(), dma.maps[0].size), (1, 1, 0x1000));
}

#[test]
fn a_missing_device_is_reported_with_what_exists() {
    let tree = three_devices();
    let error = find_uio_device(&tree.uio_root, &tree.dev_root, "rascene-adc").unwrap_err();
    let message = error.to_string();
    assert!(matches!(error, LinuxBackendError::UioNotFound { ref found, .. } if found.len() == 3), "{message}");
    assert_eq!(
        message,
        format!(
            "no UIO device named rascene-adc under {} (found: uio0 'axi-gpio', uio1 'rascene-dma', uio2 'rascene-core')",
            tree.uio_root.display()
        )
    );

    let empty = EmulatedTree::new();
    let message = find_uio_device(&empty.uio_root, &empty.dev_root, "rascene-core").unwrap_err().to_string();
    assert!(message.ends_with("(found: no UIO devices)"), "{message}");

    let missing_root = empty.dir.path().join("no/such/class");
    let message = find_uio_device(&missing_root, &empty.dev_root, "rascene-core").unwrap_err().to_string();
    assert!(
        message.contains(&missing_root.display().to_string()) && message.contains("is a UIO driver loaded"),
        "{message}"
    );
}

#[test]
fn devices_sort_numerically_and_a_name_used_twice_is_refused() {
    let tree = EmulatedTree::new();
    tree.add_uio(10, "rascene-core", &[0x4000]);
    tree.add_uio(9, "other", &[0x1000]);
    tree.add_uio(2, "rascene-core", &[0x4000]);
    let message = find_uio_device(&tree.uio_root, &tree.dev_root, "rascene-core").unwrap_err().to_string();
    assert!(
        message.starts_with("2 UIO devices are named rascene-core") && message.contains("(uio2, uio10)"),
        "{message}"
    );
    let other = find_uio_device(&tree.uio_root, &tree.dev_root, "other").unwrap();
    assert_eq!(other.index, 9);
}

#[test]
fn a_map_size_without_the_hex_prefix_is_refused_with_its_path() {
    let tree = EmulatedTree::new();
    tree.add_uio(0, "rascene-core", &[0x4000]);
    let size_path = tree.uio_root.join("uio0/maps/map0/size");
    std::fs::write(&size_path, "16384\n").unwrap();
    let message = find_uio_device(&tree.uio_root, &tree.dev_root, "rascene-core").unwrap_err().to_string();
    assert_eq!(
        message,
        format!(
            "{}: expected a hexadecimal number with a 0x prefix (e.g. 0x00004000), found \"16384\"",
            size_path.display()
        )
    );
}

#[test]
fn register_writes_land_at_map_offset_plus_register_offset() {
    let tree = three_devices();
    let node = tree.dev_root.join("uio2");
    let core = find_uio_device(&tree.uio_root, &tree.dev_root, "rascene-core").unwrap();
    let map0 = core.map_registers(0, 0x4000).unwrap();
    let map1 = core.map_registers(1, 0x2000).unwrap();
    assert_eq!((map0.len(), map1.len()), (0x4000, 0x2000));
    assert_eq!(map1.label(), "rascene-core map 1");

    map0.write32(0x008, 0x0000_0003);
    map0.write32(0x3FFC, 0xCAFE_F00D);
    map1.write32(0x010, 0xDEAD_BEEF);
    let page = page_size();
    assert_eq!(read_word_at(&node, 0x008), 3);
    assert_eq!(read_word_at(&node, 0x3FFC), 0xCAFE_F00D);
    assert_eq!(read_word_at(&node, page + 0x010), 0xDEAD_BEEF);
    // Registers are little-endian in the file, whatever the test host.
    let mut bytes = [0u8; 4];
    std::os::unix::fs::FileExt::read_exact_at(&std::fs::File::open(&node).unwrap(), &mut bytes, (page + 0x10) as u64)
        .unwrap();
    assert_eq!(bytes, [0xEF, 0xBE, 0xAD, 0xDE]);
    // Map 1 starts a page in: its writes did not touch map 0's words.
    assert_eq!(map0.read32(0x010), 0);

    // Reads see what the other side (the device) wrote, every time: volatile, not cached.
    write_word_at(&node, 0x000, 0x5253_4E53);
    assert_eq!(map0.read32(0x000), 0x5253_4E53);
    write_word_at(&node, 0x000, 0x0001_0002);
    assert_eq!(map0.read32(0x000), 0x0001_0002);
    write_word_at(&node, page + 0x1FFC, 77);
    assert_eq!(map1.read32(0x1FFC), 77);
}

#[test]
fn maps_smaller_than_the_register_map_or_missing_are_refused() {
    let tree = three_devices();
    let dma = find_uio_device(&tree.uio_root, &tree.dev_root, "rascene-dma").unwrap();
    let message = dma.map_registers(0, 0x4000).err().unwrap().to_string();
    assert_eq!(message, "UIO device rascene-dma map 0 is 0x1000 bytes; the register map needs at least 0x4000");
    let message = dma.map_registers(1, 0x1000).err().unwrap().to_string();
    assert!(message.starts_with("UIO device rascene-dma") && message.contains("has no map 1: it has 1"), "{message}");
}

#[test]
fn an_emulation_file_shorter_than_the_map_is_refused_before_mapping() {
    let tree = three_devices();
    let node = tree.dev_root.join("uio2");
    let short = page_size() + 0x1000;
    std::fs::File::options().write(true).open(&node).unwrap().set_len(short as u64).unwrap();
    let core = find_uio_device(&tree.uio_root, &tree.dev_root, "rascene-core").unwrap();
    let message = core.map_registers(1, 0x2000).err().unwrap().to_string();
    let needed = page_size() + 0x2000;
    assert_eq!(
        message,
        format!(
            "{}: a regular file standing in for a device must hold at least {needed} bytes, it holds {short}",
            node.display()
        )
    );
}

#[test]
#[should_panic(expected = "rascene-dma map 0: register offset 0x1000 is outside the 0x1000-byte map")]
fn a_register_past_the_map_is_a_driver_bug_that_panics() {
    let tree = three_devices();
    let dma = find_uio_device(&tree.uio_root, &tree.dev_root, "rascene-dma").unwrap();
    dma.map_registers(0, 0x1000).unwrap().read32(0x1000);
}

#[test]
#[should_panic(expected = "register offset 0x6 is outside the 0x1000-byte map or not 4-byte aligned")]
fn a_misaligned_register_is_a_driver_bug_that_panics() {
    let tree = three_devices();
    let dma = find_uio_device(&tree.uio_root, &tree.dev_root, "rascene-dma").unwrap();
    dma.map_registers(0, 0x1000).unwrap().write32(0x6, 1);
}

#[test]
#[should_panic(expected = "register offset 0xfffffffffffffffe is outside")]
fn an_offset_that_overflows_panics_instead_of_wrapping() {
    let tree = three_devices();
    let dma = find_uio_device(&tree.uio_root, &tree.dev_root, "rascene-dma").unwrap();
    dma.map_registers(0, 0x1000).unwrap().read32(usize::MAX - 1);
}

/// The emulator's side of an interrupt socket.
fn interrupt_pair(tree: &EmulatedTree) -> (UioInterrupt, std::os::unix::net::UnixStream) {
    let (path, listener) = tree.socket("uio2-irq");
    let irq = UioInterrupt::open(&path).unwrap();
    let (emulator, _) = listener.accept().unwrap();
    (irq, emulator)
}

#[test]
fn interrupt_enable_and_disable_write_native_endian_words() {
    let tree = EmulatedTree::new();
    let (mut irq, mut emulator) = interrupt_pair(&tree);
    irq.set_enabled(true).unwrap();
    irq.set_enabled(false).unwrap();
    irq.set_enabled(true).unwrap();
    let mut words = [0u8; 12];
    emulator.read_exact(&mut words).unwrap();
    let values: Vec<u32> = words.chunks_exact(4).map(|w| u32::from_ne_bytes(w.try_into().unwrap())).collect();
    assert_eq!(values, vec![1, 0, 1]);
}

#[test]
fn a_wait_without_an_interrupt_times_out_after_the_timeout() {
    let tree = EmulatedTree::new();
    let (mut irq, _emulator) = interrupt_pair(&tree);
    let start = Instant::now();
    assert_eq!(irq.wait(Duration::from_millis(60)).unwrap(), None);
    let waited = start.elapsed();
    assert!(waited >= Duration::from_millis(60), "returned after {waited:?}");
    assert!(waited < Duration::from_millis(1000), "returned after {waited:?}");
    // A zero timeout only checks.
    let start = Instant::now();
    assert_eq!(irq.wait(Duration::ZERO).unwrap(), None);
    assert!(start.elapsed() < Duration::from_millis(50));
    assert_eq!(irq.last_count(), None);
}

#[test]
fn waits_return_the_running_count_including_jumps_and_wrap_around() {
    let tree = EmulatedTree::new();
    let (mut irq, mut emulator) = interrupt_pair(&tree);
    // Counts as the kernel reports them: 2 interrupts missed between 2 and 5, then the u32 wraps.
    for count in [1u32, 2, 5, u32::MAX, 0, 1] {
        emulator.write_all(&count.to_ne_bytes()).unwrap();
    }
    let seen: Vec<u32> = (0..6).map(|_| irq.wait(Duration::from_secs(1)).unwrap().unwrap()).collect();
    assert_eq!(seen, vec![1, 2, 5, u32::MAX, 0, 1]);
    assert_eq!(irq.last_count(), Some(1));
    // The driver's arithmetic on these counts: missed = count - last - 1, modulo 2^32.
    let missed: Vec<u32> = seen.windows(2).map(|w| w[1].wrapping_sub(w[0]).saturating_sub(1)).collect();
    assert_eq!(missed, vec![0, 2, u32::MAX - 6, 0, 0]);
    assert_eq!(irq.wait(Duration::from_millis(10)).unwrap(), None);
}

#[test]
fn a_count_arriving_during_the_wait_wakes_it() {
    let tree = EmulatedTree::new();
    let (mut irq, mut emulator) = interrupt_pair(&tree);
    let writer = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(30));
        emulator.write_all(&42u32.to_ne_bytes()).unwrap();
        emulator
    });
    let start = Instant::now();
    assert_eq!(irq.wait(Duration::from_secs(5)).unwrap(), Some(42));
    assert!(start.elapsed() < Duration::from_secs(4));
    drop(writer.join().unwrap());
}

#[test]
fn a_closed_interrupt_channel_is_an_error_naming_it() {
    let tree = EmulatedTree::new();
    let (mut irq, emulator) = interrupt_pair(&tree);
    drop(emulator);
    let error = irq.wait(Duration::from_secs(1)).unwrap_err();
    assert_eq!(error.kind(), std::io::ErrorKind::UnexpectedEof);
    let message = error.to_string();
    assert!(message.contains("uio2-irq") && message.contains("closed by the other end"), "{message}");
}

#[test]
fn a_regular_file_is_refused_as_an_interrupt_channel() {
    let tree = three_devices();
    let node = tree.dev_root.join("uio2");
    let message = UioInterrupt::open(&node).err().unwrap().to_string();
    assert!(
        message.starts_with(&node.display().to_string()) && message.contains("Unix-domain stream socket"),
        "{message}"
    );
    let fifo = tree.dev_root.join("uio2-fifo");
    nix::unistd::mkfifo(&fifo, nix::sys::stat::Mode::S_IRUSR | nix::sys::stat::Mode::S_IWUSR).unwrap();
    let message = UioInterrupt::open(&fifo).err().unwrap().to_string();
    assert!(message.ends_with("this is a FIFO"), "{message}");
    let missing = tree.dev_root.join("uio7");
    let message = UioInterrupt::open(&missing).err().unwrap().to_string();
    assert!(message.contains("cannot open the interrupt node") && message.contains("uio7"), "{message}");
}

#[test]
fn a_board_in_use_is_refused_naming_its_node_and_is_free_again_once_closed() {
    // A character device of this test's own (a pseudo-terminal) stands in for /dev/uioN.
    let pty = nix::pty::openpty(None, None).expect("a pseudo-terminal");
    let node = std::fs::read_link(format!("/proc/self/fd/{}", std::os::fd::AsRawFd::as_raw_fd(&pty.slave))).unwrap();
    let first = UioInterrupt::open(&node).unwrap();
    let refused = UioInterrupt::open(&node).err().expect("a second program on a board in use");
    let said = refused.to_string();
    assert!(matches!(refused, LinuxBackendError::BoardInUse { .. }), "{said}");
    assert!(said.starts_with(&node.display().to_string()) && said.contains("the board is in use"), "{said}");
    drop(first);
    assert!(UioInterrupt::open(&node).is_ok(), "free again once the first has closed it");
}
