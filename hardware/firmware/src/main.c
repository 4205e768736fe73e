/*
 * ufsmm coil-driver firmware, ATmega2560 (Arduino Mega 2560 class) at 16 MHz.
 *
 * Four amplifier channels: PWM (Timers 1, 3, 4, 5, channel A, 20 kHz) + direction + enable
 * pins, see hardware/WIRING.md. Host link: USART0 at 115200 baud, COBS + CRC16 frames
 * (hardware/PROTOCOL.md, src/protocol.c).
 *
 * Safety lives here, independent of the host:
 *   - every request is clamped per coil and in total (and reported: ACK_CLAMPED, FLAG_CLAMPED);
 *   - outputs follow the request through a slew-rate limit, in the 1 kHz tick ISR;
 *   - communication watchdog: armed and no valid SET_CURRENTS for WATCHDOG_MS -> ramp to
 *     zero, disarm, latch FAULT_WATCHDOG; ARM is refused until CLEAR_FAULT;
 *   - outputs are disabled at reset (FAULT_RESET latched at boot) and on any latched fault;
 *   - the hardware watchdog (WDTO_120MS) resets a hung main loop.
 * "Measured" currents in STATUS are the applied (slew-limited) setpoints: this board has no
 * current-sense ADC wired (and the emulator has no amplifier model).
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "config.h"
#include "protocol.h"

#define PWM_TOP (F_CPU / 20000UL - 1) /* 20 kHz, 800 steps */

/* Saved reset cause; .noinit so the C runtime does not zero it after .init3 sets it. */
static uint8_t reset_cause __attribute__((section(".noinit")));

/* Read and clear MCUSR and stop the watchdog before anything else: after a WDT reset the
 * watchdog stays enabled at its shortest period and would reset us again during init. */
void early_init(void) __attribute__((naked, used, section(".init3")));
void early_init(void)
{
    reset_cause = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

/* State shared with the tick ISR. */
static volatile uint32_t now_ms;
static volatile uint32_t last_cmd_ms;
static volatile uint8_t armed;
static volatile uint16_t faults;
static volatile int16_t target_mA[N_COILS];
static volatile int16_t applied_mA[N_COILS];
static volatile int32_t i2t_avg[N_COILS]; /* running mean of I^2, mA^2 */

static uint16_t bad_frames;

/* ---- outputs ---------------------------------------------------------------------------- */
/* Direction: PA0..PA3 (D22..D25). Enable: PC0..PC3 (D37..D34). PWM: OC1A PB5 (D11),
 * OC3A PE3 (D5), OC4A PH3 (D6), OC5A PL3 (D46). */
static void outputs_init(void)
{
    PORTC &= (uint8_t)~0x0F; /* enables low first */
    DDRC |= 0x0F;
    PORTA &= (uint8_t)~0x0F;
    DDRA |= 0x0F;
    PORTB &= (uint8_t)~(1 << PB5);
    DDRB |= (1 << PB5) | (1 << PB7); /* PB7: status LED (D13) */
    PORTE &= (uint8_t)~(1 << PE3);
    DDRE |= (1 << PE3);
    PORTH &= (uint8_t)~(1 << PH3);
    DDRH |= (1 << PH3);
    PORTL &= (uint8_t)~(1 << PL3);
    DDRL |= (1 << PL3);
    /* Fast PWM mode 14 (TOP = ICRn), non-inverting on channel A, no prescaler. */
    OCR1A = 0; ICR1 = PWM_TOP; TCCR1A = (1 << COM1A1) | (1 << WGM11);
    TCCR1B = (1 << WGM13) | (1 << WGM12) | (1 << CS10);
    OCR3A = 0; ICR3 = PWM_TOP; TCCR3A = (1 << COM3A1) | (1 << WGM31);
    TCCR3B = (1 << WGM33) | (1 << WGM32) | (1 << CS30);
    OCR4A = 0; ICR4 = PWM_TOP; TCCR4A = (1 << COM4A1) | (1 << WGM41);
    TCCR4B = (1 << WGM43) | (1 << WGM42) | (1 << CS40);
    OCR5A = 0; ICR5 = PWM_TOP; TCCR5A = (1 << COM5A1) | (1 << WGM51);
    TCCR5B = (1 << WGM53) | (1 << WGM52) | (1 << CS50);
}

static void output_write(uint8_t k, int16_t mA)
{
    uint16_t mag = (uint16_t)(mA < 0 ? -mA : mA);
    uint16_t duty = (uint16_t)(((uint32_t)mag * PWM_TOP) / PWM_FULLSCALE_MA);
    uint8_t bit = (uint8_t)(1 << k);
    if (mA < 0)
        PORTA |= bit;
    else
        PORTA &= (uint8_t)~bit;
    switch (k) {
    case 0: OCR1A = duty; break;
    case 1: OCR3A = duty; break;
    case 2: OCR4A = duty; break;
    default: OCR5A = duty; break;
    }
    /* Enable only while armed or still ramping down: a disarmed/faulted board at zero has
     * every amplifier disabled. */
    if (armed || mA != 0)
        PORTC |= bit;
    else
        PORTC &= (uint8_t)~bit;
}

/* ---- 1 kHz tick: slew limit, watchdog, I^2t ----------------------------------------------- */
ISR(TIMER2_COMPA_vect)
{
    uint32_t t = ++now_ms;
    if (armed && (uint32_t)(t - last_cmd_ms) > WATCHDOG_MS) {
        faults |= FAULT_WATCHDOG;
        armed = 0;
    }
    uint8_t go = armed && !(faults & FAULT_LATCH_MASK);
    for (uint8_t k = 0; k < N_COILS; k++) {
        int16_t want = go ? target_mA[k] : 0;
        int16_t a = applied_mA[k];
        if (want > a + SLEW_MA_PER_TICK)
            a += SLEW_MA_PER_TICK;
        else if (want < a - SLEW_MA_PER_TICK)
            a -= SLEW_MA_PER_TICK;
        else
            a = want;
        applied_mA[k] = a;
        output_write(k, a);
        int32_t sq = (int32_t)a * a;
        i2t_avg[k] += (sq - i2t_avg[k]) >> I2T_SHIFT;
        if (i2t_avg[k] > I2T_RATING_MA * I2T_RATING_MA) {
            faults |= FAULT_I2T;
            armed = 0;
        }
    }
    /* LED: on while armed, 4 Hz blink while a fault is latched. */
    if (armed)
        PORTB |= (1 << PB7);
    else if ((faults & FAULT_LATCH_MASK) && (t & 0x80))
        PORTB |= (1 << PB7);
    else
        PORTB &= (uint8_t)~(1 << PB7);
}

static void tick_init(void)
{
    TCCR2A = (1 << WGM21); /* CTC */
    OCR2A = (uint8_t)(F_CPU / 128 / TICK_HZ - 1);
    TIMSK2 = (1 << OCIE2A);
    TCCR2B = (1 << CS22) | (1 << CS20); /* /128 */
}

/* ---- UART ------------------------------------------------------------------------------ */
#define RX_BUF 128 /* power of two */
static volatile uint8_t rx_buf[RX_BUF];
static volatile uint8_t rx_head, rx_tail;
static volatile uint8_t rx_overflow;

ISR(USART0_RX_vect)
{
    uint8_t c = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1) & (RX_BUF - 1));
    if (next == rx_tail) {
        rx_overflow = 1;
        return;
    }
    rx_buf[rx_head] = c;
    rx_head = next;
}

static void uart_init(void)
{
    uint16_t ubrr = (uint16_t)((F_CPU + 4 * UART_BAUD) / (8 * UART_BAUD) - 1); /* U2X */
    UBRR0H = (uint8_t)(ubrr >> 8);
    UBRR0L = (uint8_t)ubrr;
    UCSR0A = (1 << U2X0);
    UCSR0C = (1 << UCSZ01) | (1 << UCSZ00); /* 8N1 */
    UCSR0B = (1 << RXEN0) | (1 << TXEN0) | (1 << RXCIE0);
}

static int uart_getc(void)
{
    if (rx_head == rx_tail)
        return -1;
    uint8_t c = rx_buf[rx_tail];
    rx_tail = (uint8_t)((rx_tail + 1) & (RX_BUF - 1));
    return c;
}

static void uart_write(const uint8_t *p, size_t n)
{
    while (n--) {
        while (!(UCSR0A & (1 << UDRE0)))
            wdt_reset();
        UDR0 = *p++;
    }
}

static void send(uint8_t type, uint8_t seq, const uint8_t *payload, size_t len)
{
    uint8_t out[UFSMM_MAX_ENCODED];
    size_t n = ufsmm_frame_build(type, seq, payload, len, out);
    uart_write(out, n);
}

static uint32_t millis(void)
{
    uint32_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { t = now_ms; }
    return t;
}

/* ---- messages --------------------------------------------------------------------------- */
static void send_ack(uint8_t seq, uint8_t acked, uint8_t code)
{
    uint8_t p[ACK_PAYLOAD_LEN];
    p[0] = acked;
    p[1] = code;
    put_u32(&p[2], millis());
    send(MSG_ACK, seq, p, sizeof p);
}

static void send_hello(uint8_t seq)
{
    uint8_t p[HELLO_PAYLOAD_LEN];
    p[0] = UFSMM_PROTOCOL_VERSION;
    p[1] = FW_VERSION_MAJOR;
    p[2] = FW_VERSION_MINOR;
    p[3] = FW_VERSION_PATCH;
    p[4] = N_COILS;
    put_u16(&p[5], COIL_LIMIT_MA);
    put_u16(&p[7], TOTAL_LIMIT_MA);
    put_u32(&p[9], SLEW_MA_PER_S);
    put_u16(&p[13], WATCHDOG_MS);
    p[15] = reset_cause;
    put_u16(&p[16], PWM_FULLSCALE_MA);
    send(MSG_HELLO, seq, p, sizeof p);
}

static void send_status(uint8_t seq)
{
    uint8_t p[STATUS_PAYLOAD_LEN];
    uint16_t f, age;
    uint8_t a;
    uint32_t t;
    int16_t cur[N_COILS];
    int32_t e[N_COILS];
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        for (uint8_t k = 0; k < N_COILS; k++) {
            cur[k] = applied_mA[k];
            e[k] = i2t_avg[k];
        }
        f = faults;
        a = armed;
        t = now_ms;
        uint32_t d = t - last_cmd_ms;
        age = d > 0xFFFF ? 0xFFFF : (uint16_t)d;
    }
    for (uint8_t k = 0; k < N_COILS; k++) {
        put_u16(&p[2 * k], (uint16_t)cur[k]);
        uint32_t pm = (uint32_t)(e[k] / ((I2T_RATING_MA * I2T_RATING_MA) / 1000));
        put_u16(&p[8 + 2 * k], pm > 0xFFFF ? 0xFFFF : (uint16_t)pm);
    }
    put_u16(&p[16], f);
    p[18] = a;
    put_u32(&p[19], t);
    put_u16(&p[23], bad_frames);
    put_u16(&p[25], age);
    send(MSG_STATUS, seq, p, sizeof p);
}

/* Clamp per coil, then scale down together so that sum |I| <= TOTAL_LIMIT_MA. Returns 1 if
 * anything was changed. */
static uint8_t clamp_request(int16_t req[N_COILS])
{
    uint8_t clamped = 0;
    int32_t sum = 0;
    for (uint8_t k = 0; k < N_COILS; k++) {
        if (req[k] > COIL_LIMIT_MA) { req[k] = COIL_LIMIT_MA; clamped = 1; }
        if (req[k] < -COIL_LIMIT_MA) { req[k] = -COIL_LIMIT_MA; clamped = 1; }
        sum += req[k] < 0 ? -req[k] : req[k];
    }
    if (sum > TOTAL_LIMIT_MA) {
        for (uint8_t k = 0; k < N_COILS; k++)
            req[k] = (int16_t)(((int32_t)req[k] * TOTAL_LIMIT_MA) / sum); /* truncates */
        clamped = 1;
    }
    return clamped;
}

/* One valid frame. The reply rules of PROTOCOL.md ("Replies"), first match wins:
 *   unknown type -> UNKNOWN_TYPE; HELLO_REQ -> HELLO (payload ignored);
 *   wrong payload length -> BAD_LENGTH (nothing done: it wins over FAULT_LATCHED);
 *   GET_STATUS -> STATUS; DISARM, CLEAR_FAULT -> OK;
 *   ARM, SET_CURRENTS with a latched fault -> FAULT_LATCHED; SET_CURRENTS disarmed ->
 *   NOT_ARMED; else OK, or CLAMPED for a clamped SET_CURRENTS. */
static void handle(uint8_t type, uint8_t seq, const uint8_t *p, size_t len)
{
    size_t want_len;
    switch (type) {
    case MSG_HELLO_REQ:
        /* Answered whatever it carries: every firmware version must identify itself to
         * every host, including a future host that appends data to its HELLO_REQ. */
        send_hello(seq);
        return;
    case MSG_SET_CURRENTS: want_len = SET_CURRENTS_PAYLOAD_LEN; break;
    case MSG_ARM:
    case MSG_DISARM:
    case MSG_GET_STATUS:
    case MSG_CLEAR_FAULT: want_len = 0; break;
    default:
        send_ack(seq, type, ACK_UNKNOWN_TYPE);
        return;
    }
    if (len != want_len) {
        send_ack(seq, type, ACK_BAD_LENGTH);
        return;
    }
    uint8_t latched = (faults & FAULT_LATCH_MASK) != 0;
    switch (type) {
    case MSG_GET_STATUS:
        send_status(seq);
        return;
    case MSG_ARM:
        if (latched) { send_ack(seq, type, ACK_FAULT_LATCHED); return; }
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
        {
            for (uint8_t k = 0; k < N_COILS; k++) target_mA[k] = 0;
            last_cmd_ms = now_ms; /* arming starts the watchdog */
            armed = 1;
        }
        send_ack(seq, type, ACK_OK);
        return;
    case MSG_DISARM:
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
        {
            armed = 0;
            for (uint8_t k = 0; k < N_COILS; k++) target_mA[k] = 0;
        }
        send_ack(seq, type, ACK_OK);
        return;
    case MSG_CLEAR_FAULT:
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { faults = 0; }
        send_ack(seq, type, ACK_OK);
        return;
    default: { /* MSG_SET_CURRENTS */
        if (latched) { send_ack(seq, type, ACK_FAULT_LATCHED); return; }
        if (!armed) { send_ack(seq, type, ACK_NOT_ARMED); return; }
        int16_t req[N_COILS];
        for (uint8_t k = 0; k < N_COILS; k++) req[k] = get_i16(&p[2 * k]);
        uint8_t c = clamp_request(req);
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
        {
            for (uint8_t k = 0; k < N_COILS; k++) target_mA[k] = req[k];
            last_cmd_ms = now_ms;
            if (c) faults |= FLAG_CLAMPED;
        }
        send_ack(seq, type, c ? ACK_CLAMPED : ACK_OK);
        return;
    }
    }
}

static void bad_frame(void)
{
    bad_frames++;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { faults |= FLAG_BAD_FRAME; }
}

int main(void)
{
    outputs_init();
    faults = FAULT_RESET;
    if (reset_cause & (1 << WDRF)) faults |= FAULT_HW_WDT;
    if (reset_cause & (1 << BORF)) faults |= FAULT_BROWNOUT;
    tick_init();
    uart_init();
    wdt_enable(WDTO_120MS);
    sei();
    send_hello(0); /* unsolicited: the host sees every (re)boot */

    uint8_t frame[UFSMM_MAX_BODY]; /* one more non-zero byte before a delimiter: bad frame */
    uint8_t n = 0, overflow = 0;
    for (;;) {
        wdt_reset();
        if (rx_overflow) {
            rx_overflow = 0;
            overflow = 1; /* bytes were lost: the frame in progress is bad */
        }
        int c = uart_getc();
        if (c < 0)
            continue;
        if (c != 0) {
            if (n < sizeof frame)
                frame[n++] = (uint8_t)c;
            else
                overflow = 1;
            continue;
        }
        if (overflow) {
            bad_frame();
        } else if (n > 0) {
            uint8_t type, seq, payload[UFSMM_MAX_PAYLOAD];
            size_t len;
            if (ufsmm_frame_parse(frame, n, &type, &seq, payload, &len) == PROTO_OK)
                handle(type, seq, payload, len);
            else
                bad_frame();
        }
        n = 0;
        overflow = 0;
    }
}
