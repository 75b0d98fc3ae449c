/*
 * ATmega328P @ 16 MHz board file: the only file that touches AVR registers.
 *
 *  - USART0 115200 8N1, U2X (UBRR0 = 16, +2.1 % baud error, checked below),
 *    RX and TX through interrupt-driven ring buffers.
 *  - Timer2 fast PWM (WGM 3, TOP 0xFF), clk/128 -> 16e6 / (128 * 256) = 488.28 Hz,
 *    non-inverting on OC2B = PD3 (Arduino pin 3). Duty 0 / 255 disconnect OC2B
 *    and drive PD3 constantly low / high (fast PWM with OCR2B = 0 would still
 *    give a one-tick pulse every period).
 *  - Timer0 CTC, clk/64, OCR0A = 249 -> 1 kHz millisecond tick (uptime and the
 *    command watchdog in src/fw.c).
 *  - Hardware watchdog (WDT) 120 ms, reset every main-loop pass.
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "../src/fw.h"

#ifndef F_CPU
#error "F_CPU must be set (Makefile: -DF_CPU=16000000UL)"
#endif

#define BAUD 115200UL
#define UBRR_VALUE ((F_CPU + 4UL * BAUD) / (8UL * BAUD) - 1UL) /* U2X, rounded */
#define BAUD_ACTUAL (F_CPU / (8UL * (UBRR_VALUE + 1UL)))
/* Error in 0.1 %: must stay within +-2.5 % (8N1 tolerance with a good host UART). */
#define BAUD_ERR_PERMILLE                                                       \
    ((BAUD_ACTUAL > BAUD ? BAUD_ACTUAL - BAUD : BAUD - BAUD_ACTUAL) * 1000UL / BAUD)
_Static_assert(UBRR_VALUE == 16, "expected UBRR0 = 16 at 16 MHz / 115200 / U2X");
_Static_assert(BAUD_ERR_PERMILLE <= 25, "baud error above 2.5 %");

#define PWM_BIT PD3

/* ---- millisecond tick ---- */
static volatile uint32_t g_ms;

ISR(TIMER0_COMPA_vect) { g_ms++; }

static uint32_t millis(void)
{
    uint32_t v;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { v = g_ms; }
    return v;
}

/* ---- UART ring buffers (power-of-two sizes, 8-bit indices) ---- */
#define RX_SIZE 64u
#define TX_SIZE 64u
static volatile uint8_t rx_buf[RX_SIZE], tx_buf[TX_SIZE];
static volatile uint8_t rx_head, rx_tail, tx_head, tx_tail;

ISR(USART_RX_vect)
{
    uint8_t c = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1u) & (RX_SIZE - 1u));
    if (next != rx_tail) { /* full: drop; the line then fails its checksum/format */
        rx_buf[rx_head] = c;
        rx_head = next;
    }
}

ISR(USART_UDRE_vect)
{
    if (tx_tail == tx_head) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[tx_tail];
    tx_tail = (uint8_t)((tx_tail + 1u) & (TX_SIZE - 1u));
}

static int rx_pop(uint8_t *c)
{
    if (rx_tail == rx_head)
        return 0;
    *c = rx_buf[rx_tail];
    rx_tail = (uint8_t)((rx_tail + 1u) & (RX_SIZE - 1u));
    return 1;
}

static void tx_write(const char *s, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        uint8_t next = (uint8_t)((tx_head + 1u) & (TX_SIZE - 1u));
        while (next == tx_tail)
            wdt_reset(); /* buffer full: the UDRE interrupt drains it */
        tx_buf[tx_head] = (uint8_t)s[i];
        tx_head = next;
        UCSR0B |= _BV(UDRIE0);
    }
}

/* ---- PWM output ---- */
static void pwm_apply(uint8_t duty)
{
    if (duty == 0 || duty == 255) {
        if (duty)
            PORTD |= _BV(PWM_BIT);
        else
            PORTD &= (uint8_t)~_BV(PWM_BIT);
        TCCR2A &= (uint8_t)~(_BV(COM2B1) | _BV(COM2B0)); /* OC2B off: pin = PORTD3 */
    } else {
        OCR2B = fw_duty_to_ocr(duty);                  /* double-buffered, at BOTTOM */
        TCCR2A = (uint8_t)((TCCR2A & ~_BV(COM2B0)) | _BV(COM2B1)); /* clear on match */
    }
}

static void board_init(void)
{
    /* pins: PD3 output, low until the first pwm_apply */
    PORTD &= (uint8_t)~_BV(PWM_BIT);
    DDRD |= _BV(PWM_BIT);

    /* Timer2: fast PWM mode 3 (WGM21:0 = 11, WGM22 = 0), clk/128 (CS22, CS20) */
    TCCR2A = _BV(WGM21) | _BV(WGM20);
    TCCR2B = _BV(CS22) | _BV(CS20);

    /* Timer0: CTC (WGM01), clk/64, 250 counts -> 1 ms */
    TCCR0A = _BV(WGM01);
    OCR0A = 249;
    TCCR0B = _BV(CS01) | _BV(CS00);
    TIMSK0 = _BV(OCIE0A);

    /* USART0: 115200 8N1, U2X */
    UBRR0H = (uint8_t)(UBRR_VALUE >> 8);
    UBRR0L = (uint8_t)UBRR_VALUE;
    UCSR0A = _BV(U2X0);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

int main(void)
{
    /* After a watchdog reset the WDT stays enabled: clear WDRF, then disable. */
    MCUSR = 0;
    wdt_disable();

    static fw_state_t st;
    fw_init(&st);
    board_init();
    pwm_apply(st.duty);
    uint8_t applied = st.duty;
    sei();
    wdt_enable(WDTO_120MS);

    static char reply[FW_REPLY_MAX];
    for (;;) {
        wdt_reset();
        uint32_t now = millis();
        fw_tick(&st, now);
        uint8_t c;
        while (rx_pop(&c)) {
            size_t n = fw_rx_byte(&st, (char)c, now, reply);
            if (n)
                tx_write(reply, n);
        }
        if (st.duty != applied) {
            pwm_apply(st.duty);
            applied = st.duty;
        }
    }
}
