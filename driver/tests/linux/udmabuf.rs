use std::io::Read;
use std::path::PathBuf;

use rascene_driver::linux::{DmaDirection, LinuxBackendError, UdmaBuffer};
use rascene_driver::DmaBuffer;

use crate::emulation::{attribute, EmulatedTree, UdmabufSpec};

const KIB: usize = 1024;

fn roots(tree: &EmulatedTree) -> Vec<PathBuf> {
    vec![tree.udmabuf_root.clone(), tree.old_udmabuf_root.clone()]
}

fn open(tree: &EmulatedTree, name: &str, direction: DmaDirection) -> Result<UdmaBuffer, LinuxBackendError> {
    UdmaBuffer::open(name, &roots(tree), &tree.dev_root, direction)
}

#[test]
fn phys_addr_and_size_are_parsed_and_the_node_is_mapped() {
    let tree = EmulatedTree::new();
    let dir = tree.add_udmabuf(&tree.udmabuf_root, &UdmabufSpec::new("rascene-rx0", 0x8_7E00_0000, 64 * KIB));
    assert_eq!(attribute(&dir, "phys_addr"), "0x000000087e000000");
    let mut buffer = open(&tree, "rascene-rx0", DmaDirection::FromDevice).unwrap();
    assert_eq!(buffer.phys_addr(), 0x8_7E00_0000);
    assert_eq!(buffer.len(), 65536);
    assert_eq!(buffer.class_dir(), dir);
    assert!(!buffer.is_dma_coherent());
    assert_eq!(buffer.direction(), DmaDirection::FromDevice);

    buffer.as_mut_slice()[1000..1004].copy_from_slice(&[1, 2, 3, 4]);
    let node = tree.dev_root.join("rascene-rx0");
    let mut file_bytes = Vec::new();
    std::fs::File::open(&node).unwrap().read_to_end(&mut file_bytes).unwrap();
    assert_eq!(file_bytes.len(), 65536);
    assert_eq!(&file_bytes[1000..1004], &[1, 2, 3, 4]);
    // What the device writes (here: another writer of the file) is what the CPU reads.
    std::os::unix::fs::FileExt::write_all_at(
        &std::fs::File::options().write(true).open(&node).unwrap(),
        &[9; 8],
        65528,
    )
    .unwrap();
    assert_eq!(&buffer.as_slice()[65528..], &[9; 8]);
}

#[test]
fn the_older_class_directory_is_searched_second() {
    let tree = EmulatedTree::new();
    let dir = tree.add_udmabuf(&tree.old_udmabuf_root, &UdmabufSpec::new("rascene-tx", 0x3F00_0000, 8 * KIB));
    let buffer = open(&tree, "rascene-tx", DmaDirection::ToDevice).unwrap();
    assert_eq!(buffer.class_dir(), dir);
    assert_eq!((buffer.phys_addr(), buffer.len()), (0x3F00_0000, 8192));
}

#[test]
fn a_missing_buffer_is_reported_with_the_searched_directories_and_what_exists() {
    let tree = EmulatedTree::new();
    tree.add_udmabuf(&tree.udmabuf_root, &UdmabufSpec::new("udmabuf0", 0x1000_0000, 4 * KIB));
    let message = open(&tree, "rascene-rx3", DmaDirection::FromDevice).err().unwrap().to_string();
    assert_eq!(
        message,
        format!(
            "no u-dma-buf named rascene-rx3: none of {}, {} has it (found: udmabuf0)",
            tree.udmabuf_root.display(),
            tree.old_udmabuf_root.display()
        )
    );
}

#[test]
fn sync_for_device_writes_offset_size_direction_then_the_trigger() {
    let tree = EmulatedTree::new();
    let dir = tree.add_udmabuf(&tree.udmabuf_root, &UdmabufSpec::new("rascene-tx", 0x3F00_0000, 64 * KIB));
    let mut tx = open(&tree, "rascene-tx", DmaDirection::ToDevice).unwrap();
    tx.sync_for_device(0x100, 0x2000).unwrap();
    assert_eq!(attribute(&dir, "sync_offset"), "256");
    assert_eq!(attribute(&dir, "sync_size"), "8192");
    assert_eq!(attribute(&dir, "sync_direction"), "1");
    assert_eq!(attribute(&dir, "sync_for_device"), "1");
    assert_eq!(attribute(&dir, "sync_for_cpu"), "0");
    assert_eq!(tx.cache_syncs(), 1);

    // A shorter value afterwards leaves exactly that value (O_TRUNC), not "1992" over "8192".
    tx.sync_for_device(0, 12).unwrap();
    assert_eq!(attribute(&dir, "sync_offset"), "0");
    assert_eq!(attribute(&dir, "sync_size"), "12");
    assert_eq!(tx.cache_syncs(), 2);
}

/// The trigger is a FIFO: an emulated u-dma-buf that records the span attributes at the moment
/// the trigger is written, which is when the kernel reads them. The driver opens the trigger
/// once and keeps it open: each trigger is one write on the same descriptor.
#[test]
fn sync_for_cpu_sets_the_span_before_triggering() {
    let tree = EmulatedTree::new();
    let dir = tree.add_udmabuf(&tree.udmabuf_root, &UdmabufSpec::new("rascene-rx1", 0x4000_0000, 64 * KIB));
    let trigger = dir.join("sync_for_cpu");
    std::fs::remove_file(&trigger).unwrap();
    nix::unistd::mkfifo(&trigger, nix::sys::stat::Mode::S_IRUSR | nix::sys::stat::Mode::S_IWUSR).unwrap();
    let (snapshots, recorded) = std::sync::mpsc::channel();
    let recorder_dir = dir.clone();
    let recorder = std::thread::spawn(move || {
        // Blocks until the driver opens the trigger (at open); EOF when it closes it (at drop).
        let mut fifo = std::fs::File::open(recorder_dir.join("sync_for_cpu")).unwrap();
        loop {
            let mut value = [0u8; 16];
            let n = fifo.read(&mut value).unwrap();
            if n == 0 {
                return;
            }
            let snapshot = [
                String::from_utf8_lossy(&value[..n]).into_owned(),
                attribute(&recorder_dir, "sync_offset"),
                attribute(&recorder_dir, "sync_size"),
                attribute(&recorder_dir, "sync_direction"),
            ];
            snapshots.send(snapshot).unwrap();
        }
    });
    let mut rx = open(&tree, "rascene-rx1", DmaDirection::FromDevice).unwrap();
    // One sync at a time: the next starts once the recorder has seen the previous trigger.
    rx.sync_for_cpu(0, 4096).unwrap();
    assert_eq!(recorded.recv().unwrap(), ["1", "0", "4096", "2"].map(String::from));
    rx.sync_for_cpu(4096, 100).unwrap();
    assert_eq!(recorded.recv().unwrap(), ["1", "4096", "100", "2"].map(String::from));
    assert_eq!(rx.cache_syncs(), 2);
    drop(rx);
    recorder.join().unwrap();
    assert_eq!(attribute(&dir, "sync_for_device"), "0");
}

/// The attributes are opened once, at open: a sync takes no new file descriptor, so it goes on
/// when the process has none left (EMFILE), as a daemon flooded with connections may. Shown by
/// removing the attribute files after open: a driver that opened them per sync would fail.
#[test]
fn syncs_keep_the_attributes_open_from_open_on() {
    let tree = EmulatedTree::new();
    let dir = tree.add_udmabuf(&tree.udmabuf_root, &UdmabufSpec::new("rascene-rx4", 0x4100_0000, 64 * KIB));
    let mut rx = open(&tree, "rascene-rx4", DmaDirection::FromDevice).unwrap();
    rx.sync_for_cpu(0, 64).unwrap();
    for name in ["sync_offset", "sync_size", "sync_direction", "sync_for_cpu", "sync_for_device"] {
        std::fs::remove_file(dir.join(name)).unwrap();
    }
    for i in 1..100 {
        rx.sync_for_cpu(i * 64, 64).unwrap();
        rx.sync_for_device(i * 64, 64).unwrap();
    }
    assert_eq!(rx.cache_syncs(), 199);
}

#[test]
fn a_coherent_buffer_skips_the_syncs_but_still_checks_the_span() {
    let tree = EmulatedTree::new();
    let mut spec = UdmabufSpec::new("rascene-rx2", 0x5000_0000, 16 * KIB);
    spec.dma_coherent = Some("1".to_string());
    let dir = tree.add_udmabuf(&tree.udmabuf_root, &spec);
    let mut rx = open(&tree, "rascene-rx2", DmaDirection::FromDevice).unwrap();
    assert!(rx.is_dma_coherent());
    rx.sync_for_device(0, 16 * KIB).unwrap();
    rx.sync_for_cpu(0, 16 * KIB).unwrap();
    assert_eq!(rx.cache_syncs(), 0);
    for name in ["sync_offset", "sync_size", "sync_direction", "sync_for_cpu", "sync_for_device"] {
        assert_eq!(attribute(&dir, name), "0", "{name}");
    }
    let error = rx.sync_for_cpu(1, 16 * KIB).unwrap_err();
    assert_eq!(error.kind(), std::io::ErrorKind::InvalidInput);
    assert_eq!(error.to_string(), "rascene-rx2: sync of [1, 1 + 16384) outside the 16384-byte buffer");
}

#[test]
fn a_span_outside_the_buffer_is_refused_before_any_attribute_is_written() {
    let tree = EmulatedTree::new();
    let dir = tree.add_udmabuf(&tree.udmabuf_root, &UdmabufSpec::new("rascene-tx", 0x3F00_0000, 4 * KIB));
    let mut tx = open(&tree, "rascene-tx", DmaDirection::ToDevice).unwrap();
    let error = tx.sync_for_device(4000, 97).unwrap_err();
    assert_eq!(error.to_string(), "rascene-tx: sync of [4000, 4000 + 97) outside the 4096-byte buffer");
    assert!(tx.sync_for_device(usize::MAX, 2).is_err());
    assert_eq!((attribute(&dir, "sync_offset"), attribute(&dir, "sync_size")), ("0".into(), "0".into()));
    assert_eq!(tx.cache_syncs(), 0);
    // An empty span has nothing to sync.
    tx.sync_for_device(4096, 0).unwrap();
    assert_eq!(tx.cache_syncs(), 0);
}

#[test]
fn without_a_dma_coherent_attribute_the_buffer_is_synced() {
    let tree = EmulatedTree::new();
    let mut spec = UdmabufSpec::new("rascene-rx0", 0x4000_0000, 4 * KIB);
    spec.dma_coherent = None;
    let dir = tree.add_udmabuf(&tree.udmabuf_root, &spec);
    let mut rx = open(&tree, "rascene-rx0", DmaDirection::FromDevice).unwrap();
    assert!(!rx.is_dma_coherent());
    rx.sync_for_device(0, 4096).unwrap();
    assert_eq!(attribute(&dir, "sync_for_device"), "1");
    assert_eq!(attribute(&dir, "sync_direction"), "2");
}

#[test]
fn a_missing_sync_attribute_is_found_at_open() {
    let tree = EmulatedTree::new();
    let dir = tree.add_udmabuf(&tree.udmabuf_root, &UdmabufSpec::new("rascene-rx0", 0x4000_0000, 4 * KIB));
    std::fs::remove_file(dir.join("sync_direction")).unwrap();
    let message = open(&tree, "rascene-rx0", DmaDirection::FromDevice).err().unwrap().to_string();
    assert!(message.starts_with("cannot find the cache-sync attribute"), "{message}");
    assert!(message.contains(&dir.join("sync_direction").display().to_string()), "{message}");
}

#[test]
fn malformed_attributes_and_short_nodes_are_refused_with_their_paths() {
    let tree = EmulatedTree::new();
    let mut spec = UdmabufSpec::new("no-prefix", 0, 4 * KIB);
    spec.phys_addr = "3f000000".to_string();
    let dir = tree.add_udmabuf(&tree.udmabuf_root, &spec);
    let message = open(&tree, "no-prefix", DmaDirection::ToDevice).err().unwrap().to_string();
    assert_eq!(
        message,
        format!(
            "{}: expected a hexadecimal number with a 0x prefix (e.g. 0x00004000), found \"3f000000\"",
            dir.join("phys_addr").display()
        )
    );

    let mut spec = UdmabufSpec::new("hex-size", 0x1000, 4 * KIB);
    spec.size = "0x1000".to_string();
    let dir = tree.add_udmabuf(&tree.udmabuf_root, &spec);
    let message = open(&tree, "hex-size", DmaDirection::ToDevice).err().unwrap().to_string();
    assert_eq!(message, format!("{}: expected a decimal number, found \"0x1000\"", dir.join("size").display()));

    let mut spec = UdmabufSpec::new("coherent-2", 0x1000, 4 * KIB);
    spec.dma_coherent = Some("2".to_string());
    tree.add_udmabuf(&tree.udmabuf_root, &spec);
    let message = open(&tree, "coherent-2", DmaDirection::ToDevice).err().unwrap().to_string();
    assert!(message.ends_with("dma_coherent: expected 0 or 1, found \"2\""), "{message}");

    let mut spec = UdmabufSpec::new("empty", 0x1000, 0);
    spec.node_bytes = 4096;
    tree.add_udmabuf(&tree.udmabuf_root, &spec);
    let error = open(&tree, "empty", DmaDirection::ToDevice).err().unwrap();
    assert!(matches!(error, LinuxBackendError::EmptyBuffer { .. }), "{error}");

    let mut spec = UdmabufSpec::new("short-node", 0x1000, 8 * KIB);
    spec.node_bytes = 4 * KIB;
    tree.add_udmabuf(&tree.udmabuf_root, &spec);
    let message = open(&tree, "short-node", DmaDirection::ToDevice).err().unwrap().to_string();
    assert!(message.ends_with("must hold at least 8192 bytes, it holds 4096"), "{message}");
}
