//! `hwsim serve`: the simulated board in its own process, behind the Linux interfaces the
//! driver uses on the device, emulated as files and sockets under one directory. The daemon
//! runs against it with only a configuration change (the `[linux]` section this module writes).
//!
//! | on the device | emulated under `DIR` |
//! |---|---|
//! | `/sys/class/uio/uio0/name` = `rascene-core`, `maps/map0/{addr,size}` | the same files in `DIR/sys/class/uio/uio0/` |
//! | `/sys/class/uio/uio1/...` = `rascene-dma` | `DIR/sys/class/uio/uio1/` |
//! | `/sys/class/uio/uio2/...` = `rascene-comm-dma` (map 1.1) | `DIR/sys/class/uio/uio2/`, its registers on `DIR/dev/uio2` |
//! | `/dev/rascene-comm0`, `rascene-comm1`: the communication stream's buffers | files, as the others |
//! | `/dev/uio0`, `/dev/uio1`: mmapped register maps | Unix-domain stream sockets serving map 0 one access at a time |
//! | `/dev/uio0` read/write: the core's interrupt | `DIR/irq.sock`: the same 4-byte read/write semantics |
//! | `/sys/class/u-dma-buf/<name>/{phys_addr,size,dma_coherent,sync_*}` | the same files; the sync triggers are accepted and ignored |
//! | `/dev/rascene-tx`, `/dev/rascene-rx0..2`: u-dma-buf memory | files of `size` bytes the board's DMA engine maps shared |
//! | `/dev/spidev1.0`: the Sivers chip | `DIR/spi.sock`: u32 LE count N, N bytes out, N bytes back |
//!
//! Registers are sockets rather than mapped files because the board must see every access: a
//! write-1-to-clear of a bit that is already set, or re-writing the same DMA LENGTH to start the
//! next transfer, leaves a file's bytes unchanged, and reading FRAME_COUNT_LO must latch the HI
//! word. The register protocol (12-byte request: u32 LE operation 0 read / 1 write, byte offset,
//! value; 4-byte answer: the value read, or 0 once a write took effect) is the driver's
//! `SocketRegisters` (`driver/src/linux/socket_registers.rs`); this crate implements the
//! documented interface and does not depend on the driver. A malformed request (unknown
//! operation, offset outside the map or unaligned) closes that connection; the board goes on.
//!
//! DMA memory is truly shared: the daemon maps the very files the board's S2MM engine writes
//! and its MM2S engine reads, and SA / DA resolve to their physical addresses (`phys_addr`).
//! They are advertised with `dma_coherent` = 0 so that the driver runs its device code path of
//! cache syncs; the files behave coherently, which is what a sync achieves.
//!
//! For observers (tests, people), `DIR/status` holds the board's RF state as TOML
//! ([`BoardStatus`]), replaced atomically (write, then rename) within [`STATUS_POLL`] of every
//! change. Nothing here reacts to a client going away: after the daemon dies only the watchdog
//! turns RF off, as on the board.

use std::fs;
use std::io::{self, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread;
use std::time::Duration;

use rascene_proto::regmap::{core, dma};
use serde::{Deserialize, Serialize};
use thiserror::Error;
use tracing::{info, warn};

use crate::board::{Device, Pacing, SimBoard, SimConfig, SimError};
use crate::dma_memory::PAGE_BYTES;
use crate::rf::RfParams;
use crate::scene::Scene;

pub use rascene_proto::regmap::linux::{
    COMM_BUFFER_NAMES, COMM_DMA_UIO_NAME, CORE_UIO_NAME, DMA_UIO_NAME, RX_BUFFER_NAMES,
    SOCKET_REGISTER_READ as REGISTER_READ, SOCKET_REGISTER_WRITE as REGISTER_WRITE, TX_BUFFER_NAME,
};

/// Symbols each emulated communication buffer holds (the daemon's default
/// `[payload] symbols_per_transfer`).
pub const COMM_BUFFER_SYMBOLS: usize = 256;

/// Largest SPI transfer accepted: spidev's `bufsiz` cannot exceed 4 MiB in practice, and a
/// count above it is a framing error rather than a transfer.
pub const MAX_SPI_TRANSFER_BYTES: usize = 4 << 20;

/// How often the status file is brought up to date (and so how late it may show a change).
pub const STATUS_POLL: Duration = Duration::from_millis(5);

/// How long the interrupt waiter blocks before it checks whether its client went away.
const IRQ_CLIENT_POLL: Duration = Duration::from_millis(50);

/// Physical addresses shown in `maps/map0/addr` (the AXI addresses of the IP blocks in the
/// emulated bitstream; the driver does not use them).
const CORE_MAP_PHYS_ADDR: u64 = 0xA000_0000;
const DMA_MAP_PHYS_ADDR: u64 = 0xA001_0000;
const COMM_DMA_MAP_PHYS_ADDR: u64 = 0xA002_0000;

/// The files of an emulated tree under its directory.
#[derive(Debug, Clone)]
pub struct DeviceTreeLayout {
    pub dir: PathBuf,
}

impl DeviceTreeLayout {
    pub fn uio_root(&self) -> PathBuf {
        self.dir.join("sys/class/uio")
    }
    pub fn udmabuf_root(&self) -> PathBuf {
        self.dir.join("sys/class/u-dma-buf")
    }
    pub fn dev_root(&self) -> PathBuf {
        self.dir.join("dev")
    }
    pub fn irq_socket(&self) -> PathBuf {
        self.dir.join("irq.sock")
    }
    pub fn spi_socket(&self) -> PathBuf {
        self.dir.join("spi.sock")
    }
    /// Control commands, one TOML line each, e.g. `fault = { kind = "missing_tlast" }`.
    pub fn control_socket(&self) -> PathBuf {
        self.dir.join("control.sock")
    }
    pub fn status_file(&self) -> PathBuf {
        self.dir.join("status")
    }
    /// The control socket of the daemon of [`DeviceTreeLayout::daemon_config`] (`rascene
    /// --socket`; not the board's own [`DeviceTreeLayout::control_socket`]).
    pub fn daemon_control_socket(&self) -> PathBuf {
        self.dir.join("rascened-control.sock")
    }
    /// Where the daemon of [`DeviceTreeLayout::daemon_config`] takes payload packets.
    pub fn payload_socket(&self) -> PathBuf {
        self.dir.join("payload.sock")
    }
    /// The daemon configuration with the `[linux]` and `[payload]` sections for this tree.
    pub fn daemon_config(&self) -> PathBuf {
        self.dir.join("rascened.toml")
    }
}

/// The board's state as `DIR/status` shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardStatus {
    /// STATUS.RF_ON.
    pub rf_on: bool,
    /// STATUS.RUNNING: the frame trigger runs.
    pub running: bool,
    /// STATUS.WATCHDOG_EXPIRED: the watchdog turned RF off.
    pub watchdog_expired: bool,
    /// Frame starts since the board was created.
    pub frames_started: u64,
}

impl BoardStatus {
    pub fn of(board: &SimBoard) -> BoardStatus {
        // STATUS has no read side effects; reading it also services the watchdog.
        let status = board.read32(Device::Core, core::STATUS);
        BoardStatus {
            rf_on: status & core::STATUS_RF_ON != 0,
            running: status & core::STATUS_RUNNING != 0,
            watchdog_expired: status & core::STATUS_WATCHDOG_EXPIRED != 0,
            frames_started: board.frames_started(),
        }
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("four scalar fields serialise")
    }

    /// Parses the status file's text.
    pub fn parse(text: &str) -> Result<BoardStatus, String> {
        toml::from_str(text).map_err(|e| e.message().to_string())
    }

    /// Reads `path`; `None` when it does not exist (yet, or any more).
    pub fn read(path: &Path) -> Result<Option<BoardStatus>, String> {
        match fs::read_to_string(path) {
            Ok(text) => BoardStatus::parse(&text).map(Some).map_err(|e| format!("{}: {e}", path.display())),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(format!("cannot read {}: {e}", path.display())),
        }
    }
}

/// `pacing` in the configuration file, spelled as in the daemon's `[sim]` section.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PacingSetting {
    #[default]
    RealTime,
    Fast,
}

impl From<PacingSetting> for Pacing {
    fn from(setting: PacingSetting) -> Pacing {
        match setting {
            PacingSetting::RealTime => Pacing::RealTime,
            PacingSetting::Fast => Pacing::Fast,
        }
    }
}

/// The configuration file of `hwsim serve --config`; every key optional.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServeFileConfig {
    /// Scene file; the built-in default room when absent.
    pub scene: Option<PathBuf>,
    pub pacing: PacingSetting,
    /// The simulated radio, as the daemon's `[sim.rf]`.
    pub rf: RfParams,
    /// A remote peer receiving the payload stream, as the daemon's `[sim.peer]` (its
    /// modulation must be the daemon's `[payload] modulation`).
    pub peer: Option<crate::peer::PeerConfig>,
}

impl ServeFileConfig {
    pub fn from_path(path: &Path) -> Result<ServeFileConfig, ServeError> {
        let text = rascene_proto::files::read_text(path)
            .map_err(|source| ServeError::io("read the configuration", path, source))?;
        let config: ServeFileConfig = toml::from_str(&text)
            .map_err(|e| ServeError::Config { path: path.to_path_buf(), reason: e.to_string() })?;
        config.rf.validate().map_err(|e| ServeError::Config { path: path.to_path_buf(), reason: e.to_string() })?;
        if let Some(peer) = &config.peer {
            peer.validate().map_err(|e| ServeError::Config { path: path.to_path_buf(), reason: e.to_string() })?;
        }
        Ok(config)
    }

    /// The board this configuration describes, the scene loaded from its file.
    pub fn sim_config(&self) -> Result<SimConfig, ServeError> {
        let scene = match &self.scene {
            Some(path) => {
                Scene::from_path(path).map_err(|e| ServeError::Config { path: path.clone(), reason: e.to_string() })?
            }
            None => Scene::default_room(),
        };
        let mut sim = SimConfig::new(scene);
        sim.rf = self.rf.clone();
        sim.pacing = self.pacing.into();
        sim.peer = self.peer.clone();
        Ok(sim)
    }
}

#[derive(Debug, Error)]
pub enum ServeError {
    #[error("{}: {what}", .path.display())]
    Directory { path: PathBuf, what: String },
    #[error("cannot {action} {}: {source}", .path.display())]
    Io {
        action: &'static str,
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{}: {reason}", .path.display())]
    Config { path: PathBuf, reason: String },
    #[error(transparent)]
    Sim(#[from] SimError),
}

impl ServeError {
    fn io(action: &'static str, path: &Path, source: io::Error) -> ServeError {
        ServeError::Io { action, path: path.to_path_buf(), source }
    }
}

/// A simulated board served under a directory. Its threads serve until the process exits;
/// [`EmulatedBoard::remove_files`] empties the directory.
pub struct EmulatedBoard {
    layout: DeviceTreeLayout,
    board: SimBoard,
}

impl EmulatedBoard {
    /// Creates the tree under `dir` (which must be absent or empty: its contents are removed on
    /// exit), starts serving, and writes the status file and the daemon configuration last, so
    /// that everything they name is listening once they exist. On error, removes what it made.
    pub fn create(dir: &Path, config: SimConfig) -> Result<EmulatedBoard, ServeError> {
        prepare_directory(dir)?;
        let dir = fs::canonicalize(dir).map_err(|source| ServeError::io("resolve", dir, source))?;
        let layout = DeviceTreeLayout { dir };
        let result = build(&layout, config);
        if result.is_err() {
            if let Err(e) = remove_contents(&layout.dir) {
                warn!("cannot clean up {}: {e}", layout.dir.display());
            }
        }
        result
    }

    pub fn layout(&self) -> &DeviceTreeLayout {
        &self.layout
    }

    pub fn board(&self) -> &SimBoard {
        &self.board
    }

    /// Removes everything under the directory (it was empty before [`EmulatedBoard::create`]).
    /// Mapped DMA files stay valid for processes that still map them.
    pub fn remove_files(&self) -> io::Result<()> {
        remove_contents(&self.layout.dir)
    }
}

fn prepare_directory(dir: &Path) -> Result<(), ServeError> {
    match fs::read_dir(dir) {
        Ok(mut entries) => {
            if let Some(entry) = entries.next() {
                let name = entry.map(|e| e.file_name().to_string_lossy().into_owned()).unwrap_or_default();
                return Err(ServeError::Directory {
                    path: dir.to_path_buf(),
                    what: format!("must be empty or absent (its contents are removed on exit), it holds {name:?}"),
                });
            }
            Ok(())
        }
        Err(e) if e.kind() == io::ErrorKind::NotFound => {
            fs::create_dir_all(dir).map_err(|source| ServeError::io("create the directory", dir, source))
        }
        Err(e) if e.kind() == io::ErrorKind::NotADirectory => {
            Err(ServeError::Directory { path: dir.to_path_buf(), what: "is not a directory".to_string() })
        }
        Err(source) => Err(ServeError::io("list", dir, source)),
    }
}

fn build(layout: &DeviceTreeLayout, config: SimConfig) -> Result<EmulatedBoard, ServeError> {
    let frame_bytes = config.numerology.frame_samples() * dma::BYTES_PER_SAMPLE;
    let buffer_bytes = frame_bytes.div_ceil(PAGE_BYTES) * PAGE_BYTES;
    let comm_bytes = (COMM_BUFFER_SYMBOLS * config.numerology.symbol_len() * dma::BYTES_PER_SAMPLE)
        .div_ceil(PAGE_BYTES)
        * PAGE_BYTES;
    let board = SimBoard::new(config)?;
    let dev = layout.dev_root();
    create_dir(&dev)?;

    write_uio_device(&layout.uio_root().join("uio0"), CORE_UIO_NAME, CORE_MAP_PHYS_ADDR, core::MAP_SIZE)?;
    write_uio_device(&layout.uio_root().join("uio1"), DMA_UIO_NAME, DMA_MAP_PHYS_ADDR, dma::MAP_SIZE)?;
    write_uio_device(&layout.uio_root().join("uio2"), COMM_DMA_UIO_NAME, COMM_DMA_MAP_PHYS_ADDR, dma::MAP_SIZE)?;
    let buffers = std::iter::once(TX_BUFFER_NAME)
        .chain(RX_BUFFER_NAMES)
        .map(|name| (name, buffer_bytes))
        .chain(COMM_BUFFER_NAMES.map(|name| (name, comm_bytes)));
    for (name, bytes) in buffers {
        let node = dev.join(name);
        let region = board
            .alloc_dma_file(&node, bytes)
            .map_err(|source| ServeError::io("create the u-dma-buf memory", &node, source))?;
        write_udmabuf_attributes(&layout.udmabuf_root().join(name), region.phys_addr(), bytes)?;
    }

    for (node, device) in
        [(dev.join("uio0"), Device::Core), (dev.join("uio1"), Device::Dma), (dev.join("uio2"), Device::CommDma)]
    {
        let board = board.clone();
        serve_concurrently(bind(&node)?, node, move |stream| serve_registers(&board, device, stream))?;
    }
    {
        let board = board.clone();
        serve_one_at_a_time(bind(&layout.irq_socket())?, layout.irq_socket(), move |stream| {
            serve_interrupt(&board, stream)
        })?;
    }
    {
        let board = board.clone();
        serve_concurrently(bind(&layout.spi_socket())?, layout.spi_socket(), move |stream| serve_spi(&board, stream))?;
    }

    {
        let board = board.clone();
        serve_concurrently(bind(&layout.control_socket())?, layout.control_socket(), move |stream| {
            serve_control(&board, stream)
        })?;
    }

    let status_path = layout.status_file();
    let status = BoardStatus::of(&board);
    write_atomically(&status_path, &status.to_toml())?;
    {
        let board = board.clone();
        spawn("hwsim-status", move || publish_status(&board, &status_path, status))?;
    }
    write_atomically(&layout.daemon_config(), &daemon_config_text(layout)?)?;
    info!(dir = %layout.dir.display(), buffer_bytes, "emulated board serving");
    Ok(EmulatedBoard { layout: layout.clone(), board })
}

fn create_dir(path: &Path) -> Result<(), ServeError> {
    fs::create_dir_all(path).map_err(|source| ServeError::io("create the directory", path, source))
}

fn write_file(path: &Path, text: &str) -> Result<(), ServeError> {
    fs::write(path, text).map_err(|source| ServeError::io("write", path, source))
}

/// `uioN/name` and `maps/map0/{addr,size}`, printed as the kernel prints them.
fn write_uio_device(dir: &Path, name: &str, phys_addr: u64, size: usize) -> Result<(), ServeError> {
    let map = dir.join("maps/map0");
    create_dir(&map)?;
    write_file(&dir.join("name"), &format!("{name}\n"))?;
    write_file(&map.join("addr"), &format!("{phys_addr:#018x}\n"))?;
    write_file(&map.join("size"), &format!("{size:#010x}\n"))
}

/// u-dma-buf's attributes: `phys_addr` as `%pad`, `size` in decimal, and the sync attributes the
/// driver writes (plain files: the shared memory needs no cache maintenance).
fn write_udmabuf_attributes(dir: &Path, phys_addr: u64, size: usize) -> Result<(), ServeError> {
    create_dir(dir)?;
    write_file(&dir.join("phys_addr"), &format!("{phys_addr:#018x}\n"))?;
    write_file(&dir.join("size"), &format!("{size}\n"))?;
    write_file(&dir.join("dma_coherent"), "0\n")?;
    for attribute in ["sync_offset", "sync_size", "sync_direction", "sync_for_cpu", "sync_for_device"] {
        write_file(&dir.join(attribute), "0\n")?;
    }
    Ok(())
}

/// The daemon's `[linux]` section for this tree.
#[derive(Serialize)]
struct DaemonConfigFile<'a> {
    linux: LinuxSection<'a>,
    payload: PayloadSection<'a>,
    control: ControlSection<'a>,
}

/// The daemon's control socket inside the tree, likewise.
#[derive(Serialize)]
struct ControlSection<'a> {
    socket_path: &'a str,
}

/// The payload ingest inside the tree, so that daemons on different emulated boards do not
/// meet on /run/rascene or a fixed UDP port.
#[derive(Serialize)]
struct PayloadSection<'a> {
    unix_socket_path: &'a str,
    udp_bind: &'a str,
}

#[derive(Serialize)]
struct LinuxSection<'a> {
    sysfs_uio_root: &'a str,
    sysfs_udmabuf_roots: [&'a str; 1],
    dev_root: &'a str,
    core_uio_name: &'a str,
    dma_uio_name: &'a str,
    core_irq_node: &'a str,
    tx_buffer: &'a str,
    rx_buffers: [&'a str; 3],
    spidev: &'a str,
    comm_dma_uio_name: &'a str,
    comm_buffers: [&'a str; 2],
}

fn daemon_config_text(layout: &DeviceTreeLayout) -> Result<String, ServeError> {
    let paths = [
        layout.uio_root(),
        layout.udmabuf_root(),
        layout.dev_root(),
        layout.irq_socket(),
        layout.spi_socket(),
        layout.payload_socket(),
        layout.daemon_control_socket(),
    ];
    let text: Vec<&str> = paths
        .iter()
        .map(|p| {
            p.to_str().ok_or_else(|| ServeError::Directory {
                path: p.clone(),
                what: "is not valid UTF-8: the daemon's TOML configuration cannot name it".to_string(),
            })
        })
        .collect::<Result<_, _>>()?;
    let file = DaemonConfigFile {
        linux: LinuxSection {
            sysfs_uio_root: text[0],
            sysfs_udmabuf_roots: [text[1]],
            dev_root: text[2],
            core_uio_name: CORE_UIO_NAME,
            dma_uio_name: DMA_UIO_NAME,
            core_irq_node: text[3],
            tx_buffer: TX_BUFFER_NAME,
            rx_buffers: RX_BUFFER_NAMES,
            spidev: text[4],
            comm_dma_uio_name: COMM_DMA_UIO_NAME,
            comm_buffers: COMM_BUFFER_NAMES,
        },
        payload: PayloadSection { unix_socket_path: text[5], udp_bind: "127.0.0.1:0" },
        control: ControlSection { socket_path: text[6] },
    };
    let body = toml::to_string(&file).expect("strings and arrays of strings serialise");
    Ok(format!(
        "# Written by `hwsim serve --dir {}`: the daemon on this emulated board.\n\
         # rascened --config {}\n{body}",
        layout.dir.display(),
        layout.daemon_config().display()
    ))
}

/// Writes a sibling temporary file, then renames it over `path`: readers see the old or the new
/// text, never a partial one.
fn write_atomically(path: &Path, text: &str) -> Result<(), ServeError> {
    let mut temporary = path.as_os_str().to_owned();
    temporary.push(".tmp");
    let temporary = PathBuf::from(temporary);
    write_file(&temporary, text)?;
    fs::rename(&temporary, path).map_err(|source| ServeError::io("rename into place", path, source))
}

fn remove_contents(dir: &Path) -> io::Result<()> {
    for entry in fs::read_dir(dir)? {
        let entry = entry?;
        if entry.file_type()?.is_dir() {
            fs::remove_dir_all(entry.path())?;
        } else {
            fs::remove_file(entry.path())?;
        }
    }
    Ok(())
}

fn bind(path: &Path) -> Result<UnixListener, ServeError> {
    UnixListener::bind(path).map_err(|source| ServeError::io("listen on", path, source))
}

fn spawn(name: &str, f: impl FnOnce() + Send + 'static) -> Result<(), ServeError> {
    thread::Builder::new()
        .name(name.to_string())
        .spawn(f)
        .map(|_| ())
        .map_err(|source| ServeError::io("start a thread for", Path::new(name), source))
}

/// Serves every connection in its own thread (stateless register and SPI clients).
fn serve_concurrently(
    listener: UnixListener,
    path: PathBuf,
    serve: impl Fn(UnixStream) -> io::Result<()> + Send + Sync + 'static,
) -> Result<(), ServeError> {
    let serve = Arc::new(serve);
    spawn("hwsim-accept", move || {
        for stream in listener.incoming() {
            let stream = match stream {
                Ok(stream) => stream,
                Err(e) => {
                    warn!("{}: accept failed: {e}", path.display());
                    continue;
                }
            };
            let (serve, path) = (Arc::clone(&serve), path.clone());
            let spawned =
                thread::Builder::new().name("hwsim-client".into()).spawn(move || report_end(&path, serve(stream)));
            if let Err(e) = spawned {
                warn!("cannot start a thread for a client: {e}");
            }
        }
    })
}

/// Serves one connection at a time: the interrupt has one reader, whose "seen" count must not
/// be consumed by a lingering predecessor.
fn serve_one_at_a_time(
    listener: UnixListener,
    path: PathBuf,
    serve: impl Fn(UnixStream) -> io::Result<()> + Send + 'static,
) -> Result<(), ServeError> {
    spawn("hwsim-accept", move || {
        for stream in listener.incoming() {
            match stream {
                Ok(stream) => report_end(&path, serve(stream)),
                Err(e) => warn!("{}: accept failed: {e}", path.display()),
            }
        }
    })
}

fn report_end(path: &Path, result: io::Result<()>) {
    match result {
        Ok(()) => info!("{}: client disconnected", path.display()),
        Err(e) => warn!("{}: connection closed: {e}", path.display()),
    }
}

/// Fills `buffer` from the stream: `Ok(false)` on a clean end of stream before the first byte
/// (the client closed between requests), an error on one within a request.
fn read_request(stream: &mut UnixStream, buffer: &mut [u8]) -> io::Result<bool> {
    let mut filled = 0;
    while filled < buffer.len() {
        match stream.read(&mut buffer[filled..]) {
            Ok(0) if filled == 0 => return Ok(false),
            Ok(0) => {
                return Err(io::Error::new(
                    io::ErrorKind::UnexpectedEof,
                    format!("the client closed the connection within a request ({filled} of {} bytes)", buffer.len()),
                ))
            }
            Ok(n) => filled += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        }
    }
    Ok(true)
}

fn word(bytes: &[u8], index: usize) -> u32 {
    u32::from_le_bytes(bytes[4 * index..4 * index + 4].try_into().expect("a 4-byte slice"))
}

fn map_size(device: Device) -> usize {
    match device {
        Device::Core => core::MAP_SIZE,
        Device::Dma | Device::CommDma => dma::MAP_SIZE,
    }
}

/// The register protocol: every access reaches the board with its full semantics.
fn serve_registers(board: &SimBoard, device: Device, mut stream: UnixStream) -> io::Result<()> {
    let mut request = [0u8; 12];
    while read_request(&mut stream, &mut request)? {
        let (operation, offset, value) = (word(&request, 0), word(&request, 1) as usize, word(&request, 2));
        if !offset.is_multiple_of(4) || offset >= map_size(device) {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "bus error: {device:?} offset {offset:#x} is outside the {:#x}-byte map or unaligned",
                    map_size(device)
                ),
            ));
        }
        let answer = match operation {
            REGISTER_READ => board.read32(device, offset),
            REGISTER_WRITE => {
                board.write32(device, offset, value);
                0
            }
            other => {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidData,
                    format!("unknown register operation {other} (0 read, 1 write)"),
                ))
            }
        };
        stream.write_all(&answer.to_le_bytes())?;
    }
    Ok(())
}

/// The generic-uio interrupt: 4-byte writes (non-zero unmasks, 0 masks) from the client, the
/// running count (native endian) to the client at every interrupt.
fn serve_interrupt(board: &SimBoard, stream: UnixStream) -> io::Result<()> {
    // A UIO reader waits for interrupts after its open(), not for those before it.
    let _ = board.irq_wait(Duration::ZERO);
    let client_gone = Arc::new(AtomicBool::new(false));
    let waiter = {
        let (board, client_gone, mut writer) = (board.clone(), Arc::clone(&client_gone), stream.try_clone()?);
        thread::Builder::new().name("hwsim-irq".into()).spawn(move || {
            while !client_gone.load(Ordering::Relaxed) {
                if let Some(count) = board.irq_wait(IRQ_CLIENT_POLL) {
                    writer.write_all(&count.to_ne_bytes())?;
                }
            }
            Ok::<(), io::Error>(())
        })?
    };
    let mut reader = stream;
    let mut enable = [0u8; 4];
    let result = loop {
        match read_request(&mut reader, &mut enable) {
            Ok(true) => board.irq_enable(u32::from_ne_bytes(enable) != 0),
            Ok(false) => break Ok(()),
            Err(e) => break Err(e),
        }
    };
    client_gone.store(true, Ordering::Relaxed);
    let _ = reader.shutdown(std::net::Shutdown::Both);
    match waiter.join() {
        // A write to a client that already left is the ordinary end of the connection.
        Ok(_) => result,
        Err(_) => Err(io::Error::other("the interrupt waiter thread panicked")),
    }
}

/// The SPI framing: u32 LE count N and N bytes out; N bytes back, shifted in by the chip.
/// One control command: a TOML line, e.g. `fault = { kind = "rx_dma_error", error = "slave" }`.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ControlCommand {
    fault: crate::faults::Fault,
}

/// Answers every command line with `ok` or `error: <why>`; a bad line changes nothing.
fn serve_control(board: &SimBoard, stream: UnixStream) -> io::Result<()> {
    use std::io::BufRead;
    let mut reply = stream.try_clone()?;
    for line in io::BufReader::new(stream).lines() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let answer = match toml::from_str::<ControlCommand>(&line) {
            Ok(command) => {
                info!(fault = ?command.fault, "injecting");
                board.inject(command.fault);
                "ok".to_string()
            }
            Err(e) => format!("error: {}", e.message()),
        };
        writeln!(reply, "{answer}")?;
    }
    Ok(())
}

fn serve_spi(board: &SimBoard, mut stream: UnixStream) -> io::Result<()> {
    let mut count = [0u8; 4];
    let (mut tx, mut rx) = (Vec::new(), Vec::new());
    while read_request(&mut stream, &mut count)? {
        let n = u32::from_le_bytes(count) as usize;
        if n > MAX_SPI_TRANSFER_BYTES {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!("SPI transfer of {n} bytes: at most {MAX_SPI_TRANSFER_BYTES} (a framing error)"),
            ));
        }
        tx.resize(n, 0);
        rx.resize(n, 0);
        stream.read_exact(&mut tx)?;
        board.spi_transfer(&tx, &mut rx);
        stream.write_all(&rx)?;
    }
    Ok(())
}

/// Keeps the status file up to date; `last` is what it holds now.
fn publish_status(board: &SimBoard, path: &Path, mut last: BoardStatus) {
    let mut failing = false;
    loop {
        thread::sleep(STATUS_POLL);
        let status = BoardStatus::of(board);
        if status == last && !failing {
            continue;
        }
        match write_atomically(path, &status.to_toml()) {
            Ok(()) => {
                last = status;
                failing = false;
            }
            Err(e) => {
                if !failing {
                    warn!("{e}");
                }
                failing = true;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use rascene_proto::regmap::sivers;

    fn serve_in_temp_dir(pacing: Pacing) -> (tempfile::TempDir, EmulatedBoard) {
        let root = tempfile::tempdir().unwrap();
        let config = SimConfig { pacing, ..SimConfig::new(Scene::empty()) };
        let served = EmulatedBoard::create(&root.path().join("board"), config).unwrap();
        (root, served)
    }

    fn read_text(path: &Path) -> String {
        fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    }

    fn register(stream: &mut UnixStream, operation: u32, offset: u32, value: u32) -> u32 {
        let mut request = Vec::new();
        for w in [operation, offset, value] {
            request.extend_from_slice(&w.to_le_bytes());
        }
        stream.write_all(&request).unwrap();
        let mut answer = [0u8; 4];
        stream.read_exact(&mut answer).unwrap();
        u32::from_le_bytes(answer)
    }

    #[test]
    fn the_tree_holds_the_devices_the_driver_looks_up() {
        let (_root, served) = serve_in_temp_dir(Pacing::Fast);
        let layout = served.layout();
        let uio = layout.uio_root();
        assert_eq!(read_text(&uio.join("uio0/name")), "rascene-core\n");
        assert_eq!(read_text(&uio.join("uio0/maps/map0/size")), "0x00004000\n");
        assert_eq!(read_text(&uio.join("uio1/name")), "rascene-dma\n");
        assert_eq!(read_text(&uio.join("uio1/maps/map0/size")), "0x00001000\n");
        assert_eq!(read_text(&uio.join("uio2/name")), "rascene-comm-dma\n");
        assert_eq!(read_text(&uio.join("uio2/maps/map0/size")), "0x00001000\n");
        for name in COMM_BUFFER_NAMES {
            let size: usize = read_text(&layout.udmabuf_root().join(name).join("size")).trim().parse().unwrap();
            assert_eq!(size, (COMM_BUFFER_SYMBOLS * 1300 * 4usize).div_ceil(4096) * 4096, "{name}");
        }

        // 256 symbols x 1300 samples x 4 bytes, in whole pages.
        let buffer_bytes = (256 * 1300 * 4usize).div_ceil(4096) * 4096;
        let mut phys_addrs = Vec::new();
        for name in std::iter::once(TX_BUFFER_NAME).chain(RX_BUFFER_NAMES) {
            let attributes = layout.udmabuf_root().join(name);
            assert_eq!(read_text(&attributes.join("size")), format!("{buffer_bytes}\n"));
            assert_eq!(read_text(&attributes.join("dma_coherent")), "0\n");
            let phys = read_text(&attributes.join("phys_addr"));
            assert_eq!(phys.len(), 19, "0x and 16 digits and the newline: {phys:?}");
            phys_addrs.push(u64::from_str_radix(phys.trim().trim_start_matches("0x"), 16).unwrap());
            assert_eq!(fs::metadata(layout.dev_root().join(name)).unwrap().len(), buffer_bytes as u64);
        }
        for pair in phys_addrs.windows(2) {
            assert!(pair[1] >= pair[0] + buffer_bytes as u64 + 4096, "disjoint, with a guard page: {phys_addrs:x?}");
        }

        let config: toml::Table = toml::from_str(&read_text(&layout.daemon_config())).unwrap();
        let linux = config["linux"].as_table().unwrap();
        assert_eq!(linux["dev_root"].as_str().unwrap(), layout.dev_root().to_str().unwrap());
        assert_eq!(linux["core_irq_node"].as_str().unwrap(), layout.irq_socket().to_str().unwrap());
        assert_eq!(linux["spidev"].as_str().unwrap(), layout.spi_socket().to_str().unwrap());
        assert_eq!(linux["rx_buffers"].as_array().unwrap().len(), 3);

        let status = BoardStatus::read(&layout.status_file()).unwrap().unwrap();
        assert_eq!(status, BoardStatus { rf_on: false, running: false, watchdog_expired: false, frames_started: 0 });
    }

    #[test]
    fn every_register_access_reaches_the_board_and_a_bad_one_closes_only_its_connection() {
        let (_root, served) = serve_in_temp_dir(Pacing::Fast);
        let dev = served.layout().dev_root();
        let mut core_regs = UnixStream::connect(dev.join("uio0")).unwrap();
        assert_eq!(register(&mut core_regs, REGISTER_READ, core::ID as u32, 0), core::ID_VALUE);
        assert_eq!(register(&mut core_regs, REGISTER_WRITE, core::IRQ_ENABLE as u32, 3), 0);
        assert_eq!(register(&mut core_regs, REGISTER_READ, core::IRQ_ENABLE as u32, 0), 3);

        // A rejected ENABLE (frame period shorter than a burst) sets ERROR.CONFIG; the W1C write
        // clears it, and writing the same value again reaches the board again (a no-op there).
        register(&mut core_regs, REGISTER_WRITE, core::FRAME_PERIOD as u32, 1);
        register(&mut core_regs, REGISTER_WRITE, core::CONTROL as u32, core::CONTROL_ENABLE);
        assert_eq!(register(&mut core_regs, REGISTER_READ, core::ERROR as u32, 0), core::ERROR_CONFIG);
        register(&mut core_regs, REGISTER_WRITE, core::ERROR as u32, core::ERROR_CONFIG);
        assert_eq!(register(&mut core_regs, REGISTER_READ, core::ERROR as u32, 0), 0);
        register(&mut core_regs, REGISTER_WRITE, core::CONTROL as u32, core::CONTROL_ENABLE);
        assert_eq!(register(&mut core_regs, REGISTER_READ, core::ERROR as u32, 0), core::ERROR_CONFIG);

        let mut dma_regs = UnixStream::connect(dev.join("uio1")).unwrap();
        let mut request = Vec::new();
        for w in [REGISTER_READ, dma::MAP_SIZE as u32, 0] {
            request.extend_from_slice(&w.to_le_bytes());
        }
        dma_regs.write_all(&request).unwrap();
        let mut answer = [0u8; 4];
        assert_eq!(dma_regs.read(&mut answer).unwrap(), 0, "the out-of-map read closes the connection");
        let mut dma_regs = UnixStream::connect(dev.join("uio1")).unwrap();
        assert_eq!(register(&mut dma_regs, REGISTER_READ, dma::MM2S_DMASR as u32, 0), dma::DMASR_HALTED);
        assert_eq!(register(&mut core_regs, REGISTER_READ, core::ID as u32, 0), core::ID_VALUE);
    }

    #[test]
    fn dma_addresses_resolve_to_the_buffer_files() {
        let (_root, served) = serve_in_temp_dir(Pacing::Fast);
        let layout = served.layout();
        let phys = read_text(&layout.udmabuf_root().join("rascene-rx1/phys_addr"));
        let phys = u64::from_str_radix(phys.trim().trim_start_matches("0x"), 16).unwrap();
        let size: u32 = read_text(&layout.udmabuf_root().join("rascene-rx1/size")).trim().parse().unwrap();
        let mut regs = UnixStream::connect(layout.dev_root().join("uio1")).unwrap();
        let start = |regs: &mut UnixStream, address: u64, length: u32| {
            register(regs, REGISTER_WRITE, dma::MM2S_DMACR as u32, dma::DMACR_RESET);
            register(regs, REGISTER_WRITE, dma::S2MM_DMACR as u32, dma::DMACR_RUN);
            register(regs, REGISTER_WRITE, dma::S2MM_DA as u32, address as u32);
            register(regs, REGISTER_WRITE, dma::S2MM_DA_MSB as u32, (address >> 32) as u32);
            register(regs, REGISTER_WRITE, dma::S2MM_LENGTH as u32, length);
            register(regs, REGISTER_READ, dma::S2MM_DMASR as u32, 0)
        };
        assert_eq!(start(&mut regs, phys, size) & dma::DMASR_ERRORS, 0, "the whole buffer decodes");
        assert_eq!(
            start(&mut regs, phys + 4, size) & dma::DMASR_DMA_DEC_ERR,
            dma::DMASR_DMA_DEC_ERR,
            "4 bytes past it"
        );
    }

    #[test]
    fn spi_transfers_reach_the_sivers_register_file() {
        let (_root, served) = serve_in_temp_dir(Pacing::Fast);
        let mut spi = UnixStream::connect(served.layout().spi_socket()).unwrap();
        let header = sivers::header(sivers::CHIP_ID, sivers::CMD_READ);
        let tx = [header[0], header[1], 0, 0, 0, 0];
        spi.write_all(&(tx.len() as u32).to_le_bytes()).unwrap();
        spi.write_all(&tx).unwrap();
        let mut rx = [0u8; 6];
        spi.read_exact(&mut rx).unwrap();
        assert_eq!(u32::from_be_bytes(rx[2..6].try_into().unwrap()), sivers::CHIP_ID_EDER_B);
    }

    #[test]
    fn the_interrupt_socket_has_uio_semantics() {
        let (_root, served) = serve_in_temp_dir(Pacing::Fast);
        let layout = served.layout();
        let mut regs = UnixStream::connect(layout.dev_root().join("uio0")).unwrap();
        let mut irq = UnixStream::connect(layout.irq_socket()).unwrap();
        irq.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        // The server takes the client's "open" when its handler starts, after connect returns;
        // an interrupt before that belongs to the time before the open.
        thread::sleep(IRQ_CLIENT_POLL * 3);
        let next_count = |irq: &mut UnixStream| {
            let mut word = [0u8; 4];
            irq.read_exact(&mut word).unwrap();
            u32::from_ne_bytes(word)
        };
        // ERROR.CONFIG raises IRQ_STATUS.ERROR; with it enabled the line fires and masks itself.
        register(&mut regs, REGISTER_WRITE, core::IRQ_ENABLE as u32, core::IRQ_ERROR);
        register(&mut regs, REGISTER_WRITE, core::FRAME_PERIOD as u32, 1);
        register(&mut regs, REGISTER_WRITE, core::CONTROL as u32, core::CONTROL_ENABLE);
        assert_eq!(next_count(&mut irq), 1);
        // Unmasking while the line is still asserted fires again at once (level interrupt).
        irq.write_all(&1u32.to_ne_bytes()).unwrap();
        assert_eq!(next_count(&mut irq), 2);
        // Cleared, then unmasked: silence.
        register(&mut regs, REGISTER_WRITE, core::IRQ_STATUS as u32, u32::MAX);
        irq.write_all(&1u32.to_ne_bytes()).unwrap();
        irq.set_read_timeout(Some(Duration::from_millis(300))).unwrap();
        let mut word = [0u8; 4];
        let quiet = irq.read(&mut word).unwrap_err();
        assert_eq!(quiet.kind(), io::ErrorKind::WouldBlock, "no interrupt while IRQ_STATUS is clear");

        // A new client sees only the interrupts after it connected.
        drop(irq);
        register(&mut regs, REGISTER_WRITE, core::CONTROL as u32, core::CONTROL_ENABLE);
        thread::sleep(IRQ_CLIENT_POLL * 3);
        let mut irq = UnixStream::connect(layout.irq_socket()).unwrap();
        irq.set_read_timeout(Some(Duration::from_millis(300))).unwrap();
        assert_eq!(irq.read(&mut word).unwrap_err().kind(), io::ErrorKind::WouldBlock);
        register(&mut regs, REGISTER_WRITE, core::IRQ_STATUS as u32, u32::MAX);
        irq.write_all(&1u32.to_ne_bytes()).unwrap();
        register(&mut regs, REGISTER_WRITE, core::CONTROL as u32, core::CONTROL_ENABLE);
        irq.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        assert_eq!(next_count(&mut irq), 4, "the count runs on across clients");
    }

    #[test]
    fn a_directory_with_contents_is_refused_and_remove_files_empties_ours() {
        let root = tempfile::tempdir().unwrap();
        fs::write(root.path().join("keep.txt"), "mine").unwrap();
        let error = EmulatedBoard::create(root.path(), SimConfig::new(Scene::empty())).err().unwrap().to_string();
        assert!(error.contains("must be empty or absent") && error.contains("keep.txt"), "{error}");
        assert_eq!(read_text(&root.path().join("keep.txt")), "mine");

        let (_root, served) = serve_in_temp_dir(Pacing::Fast);
        served.remove_files().unwrap();
        assert_eq!(fs::read_dir(&served.layout().dir).unwrap().count(), 0);
    }
}
