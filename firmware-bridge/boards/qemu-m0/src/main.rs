//! twmr firmware on an emulated Cortex-M0 for processor-in-the-loop (PIL) runs:
//! `firmware_bridge::Firmware` compiled for `thumbv6m-none-eabi`, on QEMU's `microbit` machine
//! (an nRF51822, whose Cortex-M0 model refuses any instruction outside ARMv6-M).
//!
//! - **UART0** carries the twmr wire protocol (PROTOCOL.md): QEMU serves it on a pty that
//!   `twmr run --serial` opens like a robot's port.
//! - **Semihosting** (`BKPT 0xAB`, the console on a QEMU chardev) carries the PIL link to the
//!   plant process (`firmware_bridge::pil`): the firmware configuration at boot, then one sample
//!   of the encoders, IMU and battery per tick in, the motor outputs out.
//!
//! Lock-step: each complete host Command frame on UART0 is one tick (other frames are answered
//! without one, `Firmware::service`), with the sample the plant sent for
//! it. See README.md.
#![no_std]
#![no_main]

use core::fmt::Write as _;
use cortex_m_rt::entry;
use firmware_bridge::pil::{self, Drive, Msg, PilBoard, Text, PIL_VERSION};
use firmware_bridge::Firmware;
use ismc_proto::SCHEMA_HASH;
// every f64 operation (the estimator, the balance failsafe) through m0-float's routines, bit for
// bit the host's results and several times faster than compiler-builtins' (see its docs)
use m0_float as _;

// ---- memory-mapped registers --------------------------------------------------------------

fn reg_read(addr: usize) -> u32 {
    // SAFETY: `addr` is one of the constants below: a 4-byte-aligned peripheral register of the
    // nRF51822 (UART0) or of the Cortex-M0 system control space, always mapped; reading it has
    // no effect beyond the peripheral's documented one.
    unsafe { core::ptr::read_volatile(addr as *const u32) }
}

fn reg_write(addr: usize, v: u32) {
    // SAFETY: as in `reg_read`; these registers are not memory any Rust object lives in.
    unsafe { core::ptr::write_volatile(addr as *mut u32, v) }
}

/// nRF51 UART0 (nRF51 Series Reference Manual, chapter 29), polled; its RXDRDY event also
/// raises IRQ 2, used only to wake the core from WFI (interrupts stay masked).
mod uart0 {
    use super::{reg_read, reg_write};

    const BASE: usize = 0x4000_2000;
    const STARTRX: usize = BASE;
    const STARTTX: usize = BASE + 0x008;
    const EVENTS_RXDRDY: usize = BASE + 0x108;
    const EVENTS_TXDRDY: usize = BASE + 0x11C;
    const INTENSET: usize = BASE + 0x304;
    const ENABLE: usize = BASE + 0x500;
    const RXD: usize = BASE + 0x518;
    const TXD: usize = BASE + 0x51C;
    const INTEN_RXDRDY: u32 = 1 << 2;
    const IRQ: u32 = 2;
    const NVIC_ISER: usize = 0xE000_E100;
    const NVIC_ICPR: usize = 0xE000_E280;

    /// Enable the UART, start both directions, let RXDRDY wake the core.
    pub fn init() {
        reg_write(ENABLE, 4);
        reg_write(STARTRX, 1);
        reg_write(STARTTX, 1);
        reg_write(INTENSET, INTEN_RXDRDY);
        reg_write(NVIC_ISER, 1 << IRQ);
    }

    /// The next received byte; sleeps (WFI) while there is none.
    pub fn read_byte() -> u8 {
        loop {
            if reg_read(EVENTS_RXDRDY) != 0 {
                reg_write(EVENTS_RXDRDY, 0);
                let b = reg_read(RXD) as u8;
                // the pending IRQ only woke us; clear it so the next WFI sleeps again
                reg_write(NVIC_ICPR, 1 << IRQ);
                return b;
            }
            cortex_m_rt_wfi();
        }
    }

    /// Send `bytes`, one at a time.
    pub fn write(bytes: &[u8]) {
        for &b in bytes {
            reg_write(EVENTS_TXDRDY, 0);
            reg_write(TXD, u32::from(b));
            while reg_read(EVENTS_TXDRDY) == 0 {}
        }
    }

    fn cortex_m_rt_wfi() {
        // SAFETY: WFI only halts the core until an event or a pending interrupt; with
        // PRIMASK set (`main` masks interrupts first) no handler runs.
        unsafe { core::arch::asm!("wfi", options(nomem, nostack, preserves_flags)) }
    }

    /// One host frame: bytes up to and including the next 0x00, into `buf`; returns its
    /// length. Bytes past `buf.len()` are dropped (the firmware's decoder counts the overrun:
    /// no protocol frame is that long).
    pub fn read_frame(buf: &mut [u8]) -> usize {
        let mut n = 0;
        loop {
            let b = read_byte();
            if n < buf.len() {
                buf[n] = b;
                n += 1;
            } else if b == 0 {
                buf[n - 1] = 0;
            }
            if b == 0 {
                return n;
            }
        }
    }
}

/// ARM semihosting (the "Semihosting for AArch32 and AArch64" specification): the calls that
/// use the debug console, which QEMU connects to a chardev (`-semihosting-config chardev=`),
/// and the exit call. (A `:tt` handle would reach QEMU's own stdin and stdout instead.)
mod semihosting {
    const SYS_WRITEC: u32 = 0x03;
    const SYS_WRITE0: u32 = 0x04;
    const SYS_READC: u32 = 0x07;
    const SYS_EXIT: u32 = 0x18;
    /// `ADP_Stopped_RunTimeErrorUnknown`: QEMU exits with status 1.
    pub const EXIT_FAILURE: u32 = 0x2_0023;

    fn call(op: u32, arg: usize) -> u32 {
        let r: u32;
        // SAFETY: BKPT 0xAB is the semihosting trap: with semihosting enabled QEMU performs
        // the call `op` with the argument `arg` (a pointer the callers keep valid for what the
        // call reads, or a plain value) and returns in r0; it touches no other register and
        // writes no guest memory for the calls used here.
        unsafe {
            core::arch::asm!("bkpt 0xAB", inout("r0") op => r, in("r1") arg, options(nostack));
        }
        r
    }

    /// Write one frame (COBS bytes, no 0x00 inside, ending in its 0x00 delimiter) to the
    /// console: the bytes before the 0x00 as one string (`SYS_WRITE0`, which stops at it),
    /// then the 0x00 itself (`SYS_WRITEC`).
    pub fn write_frame(frame: &[u8]) {
        debug_assert_eq!(frame.last(), Some(&0));
        call(SYS_WRITE0, frame.as_ptr() as usize);
        let zero = 0u8;
        call(SYS_WRITEC, &zero as *const u8 as usize);
    }

    /// The next byte from the console (`SYS_READC`; QEMU halts the core until one is there).
    ///
    /// QEMU stores the byte at `SP - 1` and then returns it in r0, but Debian's QEMU 7.2
    /// fills r0 before it stores the byte (its `console_read` completes the call before
    /// `unlock_user` writes the buffer back; fixed upstream since), so r0 holds whatever was
    /// there before. The byte is read from `SP - 1` instead, which is right either way.
    pub fn read_byte() -> u8 {
        let b: u32;
        // SAFETY: the semihosting trap as in `call`; SYS_READC takes no argument block and
        // writes one byte at SP - 1, below the stack, where no live data is (AArch32 has no
        // red zone and no interrupt handler runs: PRIMASK is set). The three instructions
        // after it read that byte back, using only r0 and r2, which are declared clobbered.
        unsafe {
            core::arch::asm!(
                "bkpt 0xAB",
                "mov r2, sp",
                "subs r2, #1",
                "ldrb r0, [r2]",
                inout("r0") SYS_READC => b,
                in("r1") 0,
                out("r2") _,
            );
        }
        b as u8
    }

    /// Stop the emulator.
    pub fn exit(reason: u32) -> ! {
        call(SYS_EXIT, reason as usize);
        loop {}
    }
}

// ---- the PIL link to the plant ------------------------------------------------------------

struct Plant {
    dec: pil::Decoder,
}

impl Plant {
    fn send(&self, msg: &Msg) {
        send_msg(msg);
    }

    /// The next message from the plant (blocks).
    fn recv(&mut self) -> Msg {
        loop {
            if let Some(r) = self.dec.push(semihosting::read_byte()) {
                match r {
                    Ok(m) => return m,
                    Err(e) => panic!("PIL link from the plant: {e}"),
                }
            }
        }
    }
}

fn send_msg(msg: &Msg) {
    let mut out = [0u8; pil::MAX_WIRE_LEN];
    if let Ok(n) = pil::encode(msg, &mut out) {
        semihosting::write_frame(&out[..n]);
    }
}

/// The firmware's frames of one tick, written to UART0 after the tick. One tick sends at most
/// a HelloAck or a ParamValue, a Fault per code, a Sensor and a Heartbeat: about 250 bytes.
struct TxBuf {
    buf: [u8; 512],
    len: usize,
}

impl TxBuf {
    fn push(&mut self, frame: &[u8]) {
        // a whole frame or nothing (the host would see a seq gap), as rp-pico's queue does
        if let Some(dst) = self.buf.get_mut(self.len..self.len + frame.len()) {
            dst.copy_from_slice(frame);
            self.len += frame.len();
        }
    }
}

// ---- cost marks -----------------------------------------------------------------------------

/// Called right before `Firmware::tick`. The benchmark (`benches/pil.py`) counts the
/// instructions the core executes from the entry of this function to the entry of
/// [`pil_tick_end`], with a QEMU TCG plugin that knows both addresses from the ELF's symbols.
#[no_mangle]
#[inline(never)]
pub extern "C" fn pil_tick_begin(tick: u32) -> u32 {
    core::hint::black_box(tick)
}

/// Called right after `Firmware::tick` (see [`pil_tick_begin`]). Its body differs from that
/// one's (it returns the next tick), so that the compiler cannot fold the two into one address.
#[no_mangle]
#[inline(never)]
pub extern "C" fn pil_tick_end(tick: u32) -> u32 {
    core::hint::black_box(tick.wrapping_add(1))
}

#[entry]
fn main() -> ! {
    // SAFETY: CPSID I only sets PRIMASK: no interrupt handler ever runs; UART0's interrupt
    // only wakes the core from WFI.
    unsafe { core::arch::asm!("cpsid i", options(nomem, nostack, preserves_flags)) };
    uart0::init();
    let mut plant = Plant {
        dec: pil::Decoder::new(),
    };
    plant.send(&Msg::Boot {
        version: PIL_VERSION,
        schema_hash: SCHEMA_HASH,
    });
    let cfg = loop {
        if let Msg::Config(c) = plant.recv() {
            break c;
        }
    };
    let mut fw = match Firmware::new(PilBoard::default(), cfg) {
        Ok(fw) => fw,
        Err(e) => {
            let mut t = Text::default();
            let _ = write!(t, "{e}");
            plant.send(&Msg::Refused(t));
            semihosting::exit(semihosting::EXIT_FAILURE);
        }
    };
    plant.send(&Msg::Ready);
    loop {
        match plant.recv() {
            // a lone 0x00 on the protocol UART (a start-up flush the protocol allows): the
            // plant reads it back from the pty to see that QEMU has connected it
            Msg::Probe => {
                uart0::write(&[0]);
                plant.send(&Msg::Ready);
            }
            Msg::Go => break,
            _ => panic!("PIL link: expected Probe or Go"),
        }
    }

    let mut frame = [0u8; 256];
    let mut tx = TxBuf {
        buf: [0; 512],
        len: 0,
    };
    loop {
        let n = uart0::read_frame(&mut frame);
        if !ismc_proto::frame_is_command(&frame[..n]) {
            // lock-step: only a Command ticks; a Hello or a parameter request is answered now
            tx.len = 0;
            fw.service(&frame[..n], &mut |f: &[u8]| tx.push(f));
            uart0::write(&tx.buf[..tx.len]);
            continue;
        }
        let Msg::Sample(s) = plant.recv() else {
            panic!("PIL link: expected a Sample");
        };
        fw.board_mut().sample = s;
        tx.len = 0;
        let t = pil_tick_begin(fw.tick_count());
        fw.tick(s.now_us, &frame[..n], &mut |f: &[u8]| tx.push(f));
        pil_tick_end(t);
        let board = fw.board();
        plant.send(&Msg::Drive(Drive {
            outputs: board.outputs,
            status: fw.status(),
            faults: fw.faults(),
        }));
        uart0::write(&tx.buf[..tx.len]);
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    let mut t = Text::default();
    let _ = write!(t, "{info}");
    send_msg(&Msg::Panic(t));
    semihosting::exit(semihosting::EXIT_FAILURE)
}
