/*
 * cosim: the real firmware ELF in simavr (ATmega328P @ 16 MHz), stepped by a
 * parent process over stdin/stdout. The parent owns the clock: the MCU runs
 * only when told to, up to a simulated time, so a simulator on a fake clock
 * and the firmware stay in step and every run is deterministic.
 *
 * Usage: cosim firmware.elf
 *
 * Protocol: one request line in, exactly one reply line out (ASCII, '\n').
 * Times are simulated microseconds since power-on of this process (they keep
 * counting across MCU resets). Byte strings are lower/upper-case hex, or "-"
 * for none.
 *
 *   A <t_us> <hex>   run the MCU up to t_us (nothing if t_us <= now), then
 *                    queue <hex> for USART0 RX: the bytes go on the wire one
 *                    10-bit 115200-baud frame apart (86.8 us), the first at
 *                    t_us (or when the previous queued byte is done).
 *   R                external reset now (RESET pin / DTR of an Uno); the RX
 *                    queue is flushed.
 *   Q                quit (reply "BYE").
 *
 * Reply to A and R:
 *   OK t=<now_us> tx=<hex|-> duty=<0..1> hz=<Hz> level=<0|1> out=<0|1>
 *      rxq=<bytes> resets=<n> wdt=<n> cycles=<n>
 *   tx      USART0 TX bytes the firmware wrote since the previous reply
 *   duty    PD3 high fraction over the last full PWM period (rising edge to
 *           rising edge); with no edge for 2 nominal periods (4.1 ms) the
 *           pin is constant and duty is its level (0 or 1); "nan" while it
 *           toggles but no full period was seen yet (after power-on/reset)
 *   hz      frequency of that last period (0 when constant)
 *   level   PD3 now; out: 1 when DDRD3 makes PD3 an output
 *   rxq     queued RX bytes not yet put on the wire
 *   resets  MCU resets since start (power-on not counted), wdt: those that
 *           the parent did not ask for (the hardware watchdog fired)
 * The firmware needs about 0.2 ms after power-on or reset before its USART
 * receives: bytes on the wire before that are lost, as on hardware.
 * Errors: "ERR <message>" (the process stays usable), or on a crashed CPU
 * "ERR cpu ..." and every later A answers the same.
 *
 * The protocol channel is a private copy of fd 1; fd 1 itself is pointed at
 * stderr so stray simavr logging never corrupts it.
 *
 * Limits (simavr 1.6): byte-level UART (no bit timing, the device's +2.1 %
 * baud error is not modelled; simavr delivers a raised byte to UDR0 one frame
 * later); OCR2B writes act at once instead of at BOTTOM; no electrical model.
 */
#include <avr_ioport.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>

#include <errno.h>
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#define F_CPU 16000000u
#define CYC_PER_US 16u
/* 10 bits at 115200 baud, rounded up: 1388.9 -> 1389 cycles. Slower than the
 * device's own frame (1360 cycles at UBRR 16, U2X) so RX never overruns. */
#define BYTE_CYC 1389u
#define PWM_PERIOD_CYC 32768u /* 16 MHz / 128 / 256 */
#define CONST_AFTER_CYC (2u * PWM_PERIOD_CYC)
#define DDRD_ADDR 0x2A
#define PD3 3

static avr_t *avr;
static avr_irq_t *uart_in;
static FILE *proto; /* the parent's channel */

/* Time that survives MCU resets: simavr may restart avr->cycle at a reset. */
static uint64_t cycle_base;
static uint64_t last_raw_cycle;
static uint64_t now_cycles(void)
{
    uint64_t raw = avr->cycle;
    if (raw < last_raw_cycle) /* reset rewound the counter */
        cycle_base += last_raw_cycle - raw;
    last_raw_cycle = raw;
    return cycle_base + raw;
}

/* ---- MCU resets ---- */
static void (*core_reset)(avr_t *);
static unsigned resets, wdt_resets;
static int reset_requested;
static void on_reset(avr_t *a)
{
    if (core_reset)
        core_reset(a);
    resets++;
    if (!reset_requested)
        wdt_resets++;
}

/* ---- UART TX (firmware -> parent) ---- */
static uint8_t *tx_buf;
static size_t tx_len, tx_cap;
static void uart_out_cb(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    if (tx_len == tx_cap) {
        tx_cap = tx_cap ? 2 * tx_cap : 256;
        tx_buf = realloc(tx_buf, tx_cap);
        if (!tx_buf) {
            perror("cosim: realloc");
            exit(1);
        }
    }
    tx_buf[tx_len++] = (uint8_t)value;
}

/* ---- UART RX queue (parent -> firmware) ---- */
static uint8_t *rx_q;
static size_t rx_head, rx_len, rx_cap;
static uint64_t rx_next; /* cycle (now_cycles scale) the next byte may start */

static void rx_push(uint8_t b)
{
    if (rx_len == rx_cap) {
        if (rx_head) {
            memmove(rx_q, rx_q + rx_head, rx_len - rx_head);
            rx_len -= rx_head;
            rx_head = 0;
        }
        if (rx_len == rx_cap) {
            rx_cap = rx_cap ? 2 * rx_cap : 256;
            rx_q = realloc(rx_q, rx_cap);
            if (!rx_q) {
                perror("cosim: realloc");
                exit(1);
            }
        }
    }
    rx_q[rx_len++] = b;
}

/* ---- PD3 measurement ---- */
static int pin_level;
static uint64_t last_edge, rise_last, fall_last;
static int have_rise;
static double last_duty, last_hz;
static int have_period;

static void pd3_cb(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    int v = (int)(value & 1u);
    if (v == pin_level)
        return;
    uint64_t t = now_cycles();
    pin_level = v;
    last_edge = t;
    if (v) {
        if (have_rise && fall_last > rise_last && t > rise_last) {
            last_duty = (double)(fall_last - rise_last) / (double)(t - rise_last);
            last_hz = (double)F_CPU / (double)(t - rise_last);
            have_period = 1;
        }
        rise_last = t;
        have_rise = 1;
    } else {
        fall_last = t;
    }
}

static void measure_reset(void)
{
    pin_level = 0;
    have_rise = 0;
    have_period = 0;
    last_edge = now_cycles();
}

static int cpu_dead;
static char cpu_msg[128];

static void run_to(uint64_t target)
{
    while (!cpu_dead) {
        uint64_t now = now_cycles();
        if (rx_head < rx_len && now >= rx_next) {
            avr_raise_irq(uart_in, rx_q[rx_head++]);
            rx_next = now + BYTE_CYC;
            if (rx_head == rx_len)
                rx_head = rx_len = 0;
        }
        if (now >= target)
            break;
        int st = avr_run(avr);
        if (st == cpu_Done || st == cpu_Crashed) {
            cpu_dead = 1;
            snprintf(cpu_msg, sizeof cpu_msg, "cpu stopped (state %d) at cycle %" PRIu64, st,
                     now_cycles());
        }
    }
}

static void reply(void)
{
    uint64_t now = now_cycles();
    fprintf(proto, "OK t=%" PRIu64 " tx=", now / CYC_PER_US);
    if (!tx_len)
        fputc('-', proto);
    for (size_t i = 0; i < tx_len; i++)
        fprintf(proto, "%02x", tx_buf[i]);
    tx_len = 0;
    char duty[16];
    double hz = 0.0;
    if (now - last_edge > CONST_AFTER_CYC)
        snprintf(duty, sizeof duty, "%d", pin_level);
    else if (!have_period)
        snprintf(duty, sizeof duty, "nan"); /* toggling, no full period yet */
    else {
        snprintf(duty, sizeof duty, "%.6f", last_duty);
        hz = last_hz;
    }
    int out = (avr->data[DDRD_ADDR] >> PD3) & 1;
    fprintf(proto, " duty=%s hz=%.3f level=%d out=%d rxq=%zu resets=%u wdt=%u cycles=%" PRIu64
                   "\n",
            duty, hz, pin_level, out, rx_len - rx_head, resets, wdt_resets, now);
    fflush(proto);
}

static int hexval(int c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    if (c >= 'a' && c <= 'f')
        return c - 'a' + 10;
    if (c >= 'A' && c <= 'F')
        return c - 'A' + 10;
    return -1;
}

static void do_advance(const char *args)
{
    char *end;
    errno = 0;
    unsigned long long t_us = strtoull(args, &end, 10);
    if (end == args || errno) {
        fprintf(proto, "ERR A: expected 'A <t_us> <hex|->'\n");
        fflush(proto);
        return;
    }
    while (*end == ' ')
        end++;
    const char *hex = end;
    size_t n = strcspn(hex, " \r\n");
    if (!(n == 1 && hex[0] == '-') && n % 2) {
        fprintf(proto, "ERR A: odd number of hex digits\n");
        fflush(proto);
        return;
    }
    if (!(n == 1 && hex[0] == '-'))
        for (size_t i = 0; i < n; i++)
            if (hexval(hex[i]) < 0) {
                fprintf(proto, "ERR A: bad hex digit '%c'\n", hex[i]);
                fflush(proto);
                return;
            }
    if (cpu_dead) {
        fprintf(proto, "ERR %s\n", cpu_msg);
        fflush(proto);
        return;
    }
    run_to((uint64_t)t_us * CYC_PER_US);
    if (cpu_dead) {
        fprintf(proto, "ERR %s\n", cpu_msg);
        fflush(proto);
        return;
    }
    uint64_t now = now_cycles();
    if (rx_head == rx_len && rx_next < now)
        rx_next = now;
    if (!(n == 1 && hex[0] == '-'))
        for (size_t i = 0; i + 1 < n; i += 2)
            rx_push((uint8_t)(hexval(hex[i]) << 4 | hexval(hex[i + 1])));
    reply();
}

static void do_reset(void)
{
    now_cycles();
    reset_requested = 1;
    avr_reset(avr);
    reset_requested = 0;
    now_cycles(); /* account for a rewound counter now */
    rx_head = rx_len = 0;
    measure_reset();
    reply();
}

int main(int argc, char **argv)
{
    if (argc != 2) {
        fprintf(stderr, "usage: %s firmware.elf\n", argv[0]);
        return 2;
    }
    int fd = dup(1);
    if (fd < 0 || dup2(2, 1) < 0 || !(proto = fdopen(fd, "w"))) {
        perror("cosim: stdout");
        return 2;
    }
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(argv[1], &fw) != 0) {
        fprintf(stderr, "cosim: cannot read %s\n", argv[1]);
        return 2;
    }
    strcpy(fw.mmcu, "atmega328p");
    fw.frequency = F_CPU;
    avr = avr_make_mcu_by_name(fw.mmcu);
    if (!avr) {
        fprintf(stderr, "cosim: simavr has no atmega328p core\n");
        return 2;
    }
    avr_init(avr);
    avr->log = LOG_ERROR;
    avr_load_firmware(avr, &fw);
    core_reset = avr->reset;
    avr->reset = on_reset;

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    /* no stdio echo; no real-time sleep when the firmware polls an empty UART */
    flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart_out_cb, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), PD3), pd3_cb,
                            NULL);
    measure_reset();

    fprintf(proto, "READY mcu=atmega328p f=%u elf=%s\n", F_CPU, argv[1]);
    fflush(proto);

    char *line = NULL;
    size_t cap = 0;
    ssize_t len;
    while ((len = getline(&line, &cap, stdin)) >= 0) {
        if (len && line[len - 1] == '\n')
            line[--len] = '\0';
        if (len == 0)
            continue;
        if (line[0] == 'A' && line[1] == ' ')
            do_advance(line + 2);
        else if (!strcmp(line, "R"))
            do_reset();
        else if (!strcmp(line, "Q")) {
            fprintf(proto, "BYE\n");
            fflush(proto);
            break;
        } else {
            fprintf(proto, "ERR unknown request (want A, R or Q)\n");
            fflush(proto);
        }
    }
    free(line);
    avr_terminate(avr);
    return 0;
}
