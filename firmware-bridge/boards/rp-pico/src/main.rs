//! twmr firmware for a Raspberry Pi Pico: `firmware_bridge::Firmware` wired to a TB6612FNG,
//! an MPU-6050 on I2C0, two quadrature encoders on GPIO interrupts, a battery divider on ADC0
//! and the host link on UART0 at 921 600 Bd. See README.md for the wiring.
//!
//! Unverified on hardware, and never built for thumbv6m-none-eabi here (the target is not
//! installed in this repository's CI); it type-checks against rp2040-hal 0.12 with
//! `cargo check --target x86_64-unknown-linux-gnu`. Treat it as a starting point.
#![no_std]
#![no_main]

use core::cell::RefCell;
use critical_section::Mutex;
use embedded_hal::digital::{InputPin, OutputPin};
use firmware_bridge::{
    AxisMap, BatteryMonitor, Firmware, FirmwareConfig, HalBoard, MotorDriver, Mpu6050,
    QuadratureCounter, MPU6050_ADDR,
};
use fugit::{ExtU32, RateExtU32};
use hal::gpio::{DynPinId, FunctionI2C, FunctionSioInput, FunctionUart, Interrupt, Pin, PullUp};
use hal::pac::{self, interrupt};
use hal::uart::{DataBits, StopBits, UartConfig, UartPeripheral};
use hal::Clock;
// every f64 operation (the estimator, the balance failsafe) through m0-float's routines, bit for
// bit the host's results and several times faster than compiler-builtins' (see its docs)
use m0_float as _;
use panic_halt as _;
use rp2040_hal as hal;

/// Second-stage bootloader for the Pico's W25Q080 flash.
#[link_section = ".boot2"]
#[used]
pub static BOOT2: [u8; 256] = rp2040_boot2::BOOT_LOADER_W25Q080;

const XTAL_FREQ_HZ: u32 = 12_000_000;
const TICK_HZ: u32 = 1000;
const BAUD: u32 = 921_600;
/// PWM: 125 MHz / (2 * (TOP + 1)) phase-correct = 20 kHz, above hearing, within TB6612FNG's 100 kHz.
const PWM_TOP: u16 = 3124;
/// Battery divider: 100 kOhm over 33 kOhm -> 12.6 V reads 3.13 V.
const BATTERY_DIVIDER: f32 = (100.0 + 33.0) / 33.0;

// ---- encoders: 4x quadrature decoding in the GPIO bank interrupt --------------------------

type EncPin = Pin<DynPinId, FunctionSioInput, PullUp>;

struct Encoder {
    a: EncPin,
    b: EncPin,
    state: u8,
    count: i32,
}

impl Encoder {
    fn new(mut a: EncPin, mut b: EncPin) -> Self {
        for p in [&mut a, &mut b] {
            p.set_interrupt_enabled(Interrupt::EdgeLow, true);
            p.set_interrupt_enabled(Interrupt::EdgeHigh, true);
        }
        let mut e = Self {
            a,
            b,
            state: 0,
            count: 0,
        };
        e.state = e.read();
        e
    }

    fn read(&mut self) -> u8 {
        (u8::from(self.a.is_high().unwrap_or(false)) << 1)
            | u8::from(self.b.is_high().unwrap_or(false))
    }

    fn update(&mut self) {
        // Index: previous AB << 2 | new AB. Invalid (double) transitions count 0.
        const STEP: [i8; 16] = [0, -1, 1, 0, 1, 0, 0, -1, -1, 0, 0, 1, 0, 1, -1, 0];
        for p in [&mut self.a, &mut self.b] {
            p.clear_interrupt(Interrupt::EdgeLow);
            p.clear_interrupt(Interrupt::EdgeHigh);
        }
        let s = self.read();
        let step = STEP[usize::from((self.state << 2) | s)];
        self.count = self.count.wrapping_add(i32::from(step));
        self.state = s;
    }
}

static ENCODERS: Mutex<RefCell<Option<[Encoder; 2]>>> = Mutex::new(RefCell::new(None));

#[interrupt]
fn IO_IRQ_BANK0() {
    critical_section::with(|cs| {
        if let Some(encs) = ENCODERS.borrow_ref_mut(cs).as_mut() {
            for e in encs.iter_mut() {
                e.update();
            }
        }
    });
}

/// Reads one encoder's count out of the interrupt-owned state.
struct EncoderCount(usize);

impl QuadratureCounter for EncoderCount {
    fn count(&mut self) -> i32 {
        critical_section::with(|cs| {
            ENCODERS
                .borrow_ref(cs)
                .as_ref()
                .map_or(0, |e| e[self.0].count)
        })
    }
}

// ---- battery ------------------------------------------------------------------------------

struct Battery<P> {
    adc: hal::Adc,
    pin: P,
}

impl<P: hal::adc::AdcChannel> BatteryMonitor for Battery<P> {
    fn volts(&mut self) -> f32 {
        match self.adc.read(&mut self.pin) {
            Ok(raw) => f32::from(raw) * (3.3 / 4096.0) * BATTERY_DIVIDER,
            Err(_) => 0.0,
        }
    }
}

// ---- host link: software TX queue drained into the UART FIFO while waiting for the tick ---

struct TxQueue {
    buf: [u8; 1024],
    head: usize,
    len: usize,
}

impl TxQueue {
    fn push(&mut self, bytes: &[u8]) {
        // Drop whole frames that do not fit (the host sees a seq gap) rather than block.
        if self.len + bytes.len() > self.buf.len() {
            return;
        }
        for &b in bytes {
            let i = (self.head + self.len) % self.buf.len();
            self.buf[i] = b;
            self.len += 1;
        }
    }

    /// The contiguous bytes at the front of the queue.
    fn front(&self) -> &[u8] {
        let end = (self.head + self.len).min(self.buf.len());
        &self.buf[self.head..end]
    }

    fn pop(&mut self, n: usize) {
        self.head = (self.head + n) % self.buf.len();
        self.len -= n;
    }
}

#[hal::entry]
fn main() -> ! {
    let mut pac = pac::Peripherals::take().unwrap();
    let mut watchdog = hal::Watchdog::new(pac.WATCHDOG);
    let clocks = hal::clocks::init_clocks_and_plls(
        XTAL_FREQ_HZ,
        pac.XOSC,
        pac.CLOCKS,
        pac.PLL_SYS,
        pac.PLL_USB,
        &mut pac.RESETS,
        &mut watchdog,
    )
    .ok()
    .unwrap();
    let sio = hal::Sio::new(pac.SIO);
    let pins = hal::gpio::Pins::new(
        pac.IO_BANK0,
        pac.PADS_BANK0,
        sio.gpio_bank0,
        &mut pac.RESETS,
    );
    let timer = hal::Timer::new(pac.TIMER, &mut pac.RESETS, &clocks);

    // TB6612FNG: STBY low (outputs off) until both channels are coasted.
    let mut stby = pins.gpio8.into_push_pull_output();
    let _ = stby.set_low();
    let mut slices = hal::pwm::Slices::new(pac.PWM, &mut pac.RESETS);
    let pwm = &mut slices.pwm2;
    pwm.set_ph_correct();
    pwm.set_div_int(1);
    pwm.set_top(PWM_TOP);
    pwm.enable();
    let mut pwm_a = slices.pwm2.channel_a;
    let _ = pwm_a.output_to(pins.gpio4);
    let mut pwm_b = slices.pwm2.channel_b;
    let _ = pwm_b.output_to(pins.gpio5);
    let mut left = MotorDriver::new(
        pwm_a,
        pins.gpio2.into_push_pull_output().into_dyn_pin(),
        pins.gpio3.into_push_pull_output().into_dyn_pin(),
    );
    // The right motor is mounted mirror-wise: forward is the other way round.
    let mut right = MotorDriver::new(
        pwm_b,
        pins.gpio6.into_push_pull_output().into_dyn_pin(),
        pins.gpio7.into_push_pull_output().into_dyn_pin(),
    )
    .inverted(true);
    let _ = left.coast();
    let _ = right.coast();
    let _ = stby.set_high();

    // MPU-6050 on I2C0 (GP16 SDA, GP17 SCL), 400 kHz. A failed init shows up as ImuReadError.
    let sda = pins.gpio16.reconfigure::<FunctionI2C, PullUp>();
    let scl = pins.gpio17.reconfigure::<FunctionI2C, PullUp>();
    let i2c = hal::I2C::i2c0(
        pac.I2C0,
        sda,
        scl,
        400.kHz(),
        &mut pac.RESETS,
        &clocks.system_clock,
    );
    let mut imu = Mpu6050::new(i2c, MPU6050_ADDR);
    let _ = imu.init();

    // Encoders: left A/B GP10/GP11, right A/B GP12/GP13 (pull-ups; open-collector Hall outputs).
    let encs = [
        Encoder::new(
            pins.gpio10.into_pull_up_input().into_dyn_pin(),
            pins.gpio11.into_pull_up_input().into_dyn_pin(),
        ),
        Encoder::new(
            pins.gpio12.into_pull_up_input().into_dyn_pin(),
            pins.gpio13.into_pull_up_input().into_dyn_pin(),
        ),
    ];
    critical_section::with(|cs| ENCODERS.borrow(cs).replace(Some(encs)));
    // SAFETY: the handler only touches ENCODERS, which is initialised above.
    unsafe { pac::NVIC::unmask(pac::Interrupt::IO_IRQ_BANK0) };

    // Battery divider on ADC0 (GP26).
    let adc = hal::Adc::new(pac.ADC, &mut pac.RESETS);
    let Ok(adc_pin) = hal::adc::AdcPin::new(pins.gpio26.into_floating_input()) else {
        loop {
            cortex_m::asm::wfi();
        }
    };

    // Host link: UART0 on GP0 (TX) / GP1 (RX).
    let uart_pins = (
        pins.gpio0.into_function::<FunctionUart>(),
        pins.gpio1.into_function::<FunctionUart>(),
    );
    let uart = UartPeripheral::new(pac.UART0, uart_pins, &mut pac.RESETS)
        .enable(
            UartConfig::new(BAUD.Hz(), DataBits::Eight, None, StopBits::One),
            clocks.peripheral_clock.freq(),
        )
        .unwrap();

    let board = HalBoard {
        motor_left: left,
        motor_right: right,
        enc_left: EncoderCount(0),
        enc_right: EncoderCount(1),
        imu,
        battery: Battery { adc, pin: adc_pin },
        // MPU-6050 mounted with its x axis forward, y along the axle, z up the body.
        axes: AxisMap::default(),
    };
    let mut cfg = FirmwareConfig {
        tick_rate_hz: TICK_HZ,
        // the tick timer below is programmed once for TICK_HZ: refuse another TickRateHz
        // rather than report a rate the timer does not run at
        fixed_tick_rate: true,
        ..FirmwareConfig::default()
    };
    // Right encoder counts down when the (mirrored) right wheel rolls forward: check on the bench.
    cfg.estimator.encoder_sign = [1.0, -1.0];
    let Ok(mut fw) = Firmware::new(board, cfg) else {
        loop {
            cortex_m::asm::wfi();
        }
    };

    // Hardware watchdog: reset (motors off: pins float, STBY is pulled low) if a tick hangs.
    watchdog.start(20_000.micros());

    let mut tx = TxQueue {
        buf: [0; 1024],
        head: 0,
        len: 0,
    };
    let mut rx = [0u8; 256];
    let mut rx_len = 0usize;
    // A lone 0x00 flushes a host decoder that joined mid-frame.
    tx.push(&[0]);
    let period_us = 1_000_000 / TICK_HZ;
    let mut deadline = timer.get_counter_low().wrapping_add(period_us);
    loop {
        // Absolute deadlines; meanwhile move bytes between the UART FIFOs and our buffers.
        while (timer.get_counter_low().wrapping_sub(deadline) as i32) < 0 {
            if tx.len > 0 {
                if let Ok(rest) = uart.write_raw(tx.front()) {
                    let sent = tx.front().len() - rest.len();
                    tx.pop(sent);
                }
            }
            if rx_len < rx.len() {
                if let Ok(n) = uart.read_raw(&mut rx[rx_len..]) {
                    rx_len += n;
                }
            }
        }
        deadline = deadline.wrapping_add(period_us);
        let now = timer.get_counter_low();
        fw.tick(now, &rx[..rx_len], &mut |frame: &[u8]| tx.push(frame));
        rx_len = 0;
        watchdog.feed();
    }
}
