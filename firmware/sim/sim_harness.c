/*
 * simavr harness: runs the real firmware ELF (ATmega328P @ 16 MHz) and checks
 *  1. every exchange of protocol-golden.txt through the simulated USART0,
 *  2. frequency and duty on PD3 (OC2B), measured from the pin's edges with
 *     cycle timestamps, at duty 0, 1, 128, 254, 255,
 *  3. the command watchdog: neutral 250-260 ms after the last command
 *     (and the $CFG timeout), one timeout counted, none at power-on,
 *  4. the hardware watchdog is enabled and fed (no reset during a long idle).
 *
 * Usage: sim_harness firmware.elf protocol-golden.txt
 *
 * Limits of the simulation (simavr 1.6), stated honestly:
 *  - simavr models Timer2 modes 0, 2, 3, 7 only; the firmware uses fast PWM
 *    (mode 3), which it models. OCR2B writes are applied at once in simavr
 *    (hardware double-buffers them to BOTTOM), so the harness skips a few
 *    periods after each change before measuring.
 *  - The UART is byte-level (no bit timing or framing errors; the +2.1 % baud
 *    error is not simulated); bytes are fed one per 10-bit frame time.
 *  - Electrical behaviour of the pin (rise times, level shifter) is not modelled.
 */
#include <avr_ioport.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define F_CPU 16000000.0
#define PWM_HZ (F_CPU / 128.0 / 256.0)             /* 488.28 Hz */
#define PERIOD_CYC (128.0 * 256.0)                 /* 32768 cycles */
#define BYTE_CYC 1360u                             /* 10 bits at UBRR 16, U2X: 10*8*17 */
#define MS(x) ((avr_cycle_count_t)((x) * 16000.0))

static avr_t *avr;
static avr_irq_t *uart_in;
static int g_pass, g_fail;

static void check(int ok, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    if (ok) {
        g_pass++;
        printf("  ok    ");
    } else {
        g_fail++;
        printf("  FAIL  ");
    }
    vprintf(fmt, ap);
    printf("\n");
    va_end(ap);
}

/* ---- UART ---- */
static char rx_line[256];
static size_t rx_len;
static int rx_done;

static void uart_out_cb(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    if (rx_len < sizeof rx_line - 1)
        rx_line[rx_len++] = (char)value;
    rx_line[rx_len] = '\0';
    if ((char)value == '\n')
        rx_done = 1;
}

/* ---- PD3 edge log ---- */
#define MAX_EDGES 200000
static avr_cycle_count_t edge_t[MAX_EDGES];
static uint8_t edge_v[MAX_EDGES];
static size_t n_edges;
static int pin_level = -1;

static void pd3_cb(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    int v = (int)(value & 1);
    if (v == pin_level)
        return;
    pin_level = v;
    if (n_edges < MAX_EDGES) {
        edge_t[n_edges] = avr->cycle;
        edge_v[n_edges] = (uint8_t)v;
        n_edges++;
    }
}

static void run_until(avr_cycle_count_t target, const char *tx, size_t txlen,
                      avr_cycle_count_t *last_tx_cycle)
{
    size_t pos = 0;
    avr_cycle_count_t next_tx = avr->cycle;
    while (avr->cycle < target || pos < txlen) {
        if (pos < txlen && avr->cycle >= next_tx) {
            avr_raise_irq(uart_in, (uint8_t)tx[pos++]);
            next_tx = avr->cycle + BYTE_CYC + 40; /* a bit slower than the wire: no fifo build-up */
            if (pos == txlen && last_tx_cycle)
                *last_tx_cycle = avr->cycle;
        }
        int st = avr_run(avr);
        if (st == cpu_Done || st == cpu_Crashed) {
            printf("  FAIL  simulated CPU stopped (state %d) at cycle %llu\n", st,
                   (unsigned long long)avr->cycle);
            exit(1);
        }
    }
}

static void run_ms(double ms) { run_until(avr->cycle + MS(ms), NULL, 0, NULL); }

/* Send one line (CRLF appended), wait for a reply line; returns it without CRLF
 * ("" on no reply within 30 ms). *t_end: cycle the last byte's frame ended. */
static const char *exchange(const char *line, avr_cycle_count_t *t_end)
{
    char buf[300];
    snprintf(buf, sizeof buf, "%s\r\n", line);
    rx_len = 0;
    rx_done = 0;
    rx_line[0] = '\0';
    avr_cycle_count_t last = 0;
    run_until(avr->cycle, buf, strlen(buf), &last);
    if (t_end)
        *t_end = last + BYTE_CYC; /* LF raised at the start of its frame */
    avr_cycle_count_t deadline = avr->cycle + MS(30);
    while (!rx_done && avr->cycle < deadline)
        run_until(avr->cycle + 100, NULL, 0, NULL);
    static char out[256];
    size_t n = rx_len;
    if (rx_done && n >= 2 && rx_line[n - 2] == '\r')
        n -= 2;
    else if (rx_done)
        n = 0; /* not CRLF-terminated: report as missing */
    memcpy(out, rx_line, n);
    out[n] = '\0';
    return out;
}

static const char *mk(const char *payload)
{
    static char buf[64];
    unsigned ck = 0;
    for (const char *p = payload; *p; p++)
        ck ^= (unsigned char)*p;
    snprintf(buf, sizeof buf, "$%s*%02X", payload, ck);
    return buf;
}

static int checksum_ok(const char *s)
{
    size_t n = strlen(s);
    if (n < 4 || s[0] != '$' || s[n - 3] != '*')
        return 0;
    unsigned ck = 0;
    for (size_t i = 1; i < n - 3; i++)
        ck ^= (unsigned char)s[i];
    char hh[3];
    snprintf(hh, sizeof hh, "%02X", ck);
    return s[n - 2] == hh[0] && s[n - 1] == hh[1];
}

static void sim_reset(void)
{
    avr_reset(avr);
    n_edges = 0;
    pin_level = -1;
}

/* ---- 1. golden file ---- */
static void test_golden(const char *path)
{
    printf("golden exchanges (%s) through the real ELF:\n", path);
    FILE *f = fopen(path, "r");
    if (!f) {
        check(0, "cannot open %s", path);
        return;
    }
    char line[512], sent[512] = "", got[256] = "";
    int lineno = 0, n = 0, bad = 0;
    while (fgets(line, sizeof line, f)) {
        lineno++;
        line[strcspn(line, "\r\n")] = '\0';
        if (line[0] == '#' || line[0] == '\0')
            continue;
        if (!strncmp(line, "> ", 2)) {
            snprintf(sent, sizeof sent, "%s", line + 2);
            snprintf(got, sizeof got, "%s", exchange(line + 2, NULL));
        } else if (!strncmp(line, "< ", 2)) {
            const char *want = line + 2;
            size_t wl = strlen(want);
            int ok;
            if (wl >= 3 && !strcmp(want + wl - 3, "..."))
                ok = !strncmp(got, want, wl - 3) && checksum_ok(got);
            else
                ok = !strcmp(got, want);
            n++;
            if (!ok)
                bad++;
            printf("  %-5s %-44s -> %s%s%s\n", ok ? "ok" : "FAIL", sent, got,
                   ok ? "" : "   expected ", ok ? "" : want);
            if (ok)
                g_pass++;
            else
                g_fail++;
        } else if (!strcmp(line, "= reset")) {
            printf("  reset\n");
            sim_reset();
            run_ms(1);
        } else {
            check(0, "%s:%d: unknown line", path, lineno);
        }
    }
    fclose(f);
    check(n >= 60 && bad == 0, "golden: %d exchanges, %d mismatches", n, bad);
}

/* ---- 2. PWM on PD3 ---- */
struct pwm_meas {
    double duty_pct, freq_hz, min_period, max_period;
    size_t rising, edges;
    int level_at_start;
};

static int level_at(avr_cycle_count_t t)
{
    int lvl = 0;
    for (size_t i = 0; i < n_edges && edge_t[i] <= t; i++)
        lvl = edge_v[i];
    return lvl;
}

/* Measure on [a, b). With edges, the duty is taken over whole periods only
 * (first to last rising edge in the window), so a partial period does not
 * bias it; with no edges it is the constant level. */
static struct pwm_meas measure(avr_cycle_count_t a, avr_cycle_count_t b)
{
    struct pwm_meas m = {0};
    m.level_at_start = level_at(a);
    m.min_period = 1e30;
    avr_cycle_count_t first_rise = 0, last_rise = 0, high = 0, high_at_last_rise = 0, rise = 0;
    for (size_t i = 0; i < n_edges; i++) {
        if (edge_t[i] <= a || edge_t[i] >= b)
            continue;
        m.edges++;
        if (edge_v[i]) {
            if (last_rise) {
                double p = (double)(edge_t[i] - last_rise);
                if (p < m.min_period) m.min_period = p;
                if (p > m.max_period) m.max_period = p;
            } else {
                first_rise = edge_t[i];
            }
            last_rise = rise = edge_t[i];
            high_at_last_rise = high;
            m.rising++;
        } else if (rise) {
            high += edge_t[i] - rise;
            rise = 0;
        }
    }
    if (m.rising >= 2) {
        m.duty_pct = 100.0 * (double)high_at_last_rise / (double)(last_rise - first_rise);
        m.freq_hz = F_CPU * (double)(m.rising - 1) / (double)(last_rise - first_rise);
    } else {
        m.duty_pct = m.edges ? -1.0 : 100.0 * m.level_at_start;
    }
    return m;
}

static void test_pwm(void)
{
    printf("PWM on PD3 (OC2B), nominal %.2f Hz:\n", PWM_HZ);
    const int duties[] = {0, 1, 128, 254, 255, 1, 0, 128};
    for (size_t i = 0; i < sizeof duties / sizeof duties[0]; i++) {
        int d = duties[i];
        char p[16];
        snprintf(p, sizeof p, "PWM,%d", d);
        char want[64];
        snprintf(p, sizeof p, "ACK,%d", d);
        snprintf(want, sizeof want, "%s", mk(p));
        snprintf(p, sizeof p, "PWM,%d", d);
        const char *got = exchange(mk(p), NULL);
        check(!strcmp(got, want), "%s -> %s", mk(p), got);
        run_ms(10); /* settle: several periods */
        avr_cycle_count_t a = avr->cycle;
        run_ms(100); /* 48.8 periods, well inside the 250 ms command timeout */
        struct pwm_meas m = measure(a, avr->cycle);
        double want_pct = 100.0 * d / 255.0;
        check(m.duty_pct - want_pct < 0.5 && want_pct - m.duty_pct < 0.5,
              "duty %3d: measured %.3f %% (command %.3f %%, error %+.3f %%)", d, m.duty_pct,
              want_pct, m.duty_pct - want_pct);
        if (d == 0 || d == 255) {
            check(m.edges == 0 && m.level_at_start == (d == 255),
                  "duty %3d: pin constantly %s, %zu edges in 100 ms (no spikes)", d,
                  d ? "high" : "low", m.edges);
        } else {
            double fmin = F_CPU / m.max_period, fmax = F_CPU / m.min_period;
            check(m.rising >= 40 && fmin > PWM_HZ * 0.99 && fmax < PWM_HZ * 1.01,
                  "duty %3d: frequency %.2f Hz (each period %.2f..%.2f Hz, %zu periods, "
                  "error %+.3f %%)",
                  d, m.freq_hz, fmin, fmax, m.rising - 1, 100.0 * (m.freq_hz / PWM_HZ - 1.0));
        }
    }
}

/* ---- 3. command watchdog ---- */
/* Start of the first high pulse after t whose width matches `duty` (within 1 %). */
static avr_cycle_count_t first_pulse_of(avr_cycle_count_t t, int duty, int *found)
{
    double want = (double)((duty * 256 + 127) / 255) * 128.0; /* cycles high */
    for (size_t i = 0; i + 1 < n_edges; i++) {
        if (edge_t[i] < t || edge_v[i] != 1 || edge_v[i + 1] != 0)
            continue;
        double w = (double)(edge_t[i + 1] - edge_t[i]);
        if (w > want * 0.99 && w < want * 1.01) {
            *found = 1;
            return edge_t[i];
        }
    }
    *found = 0;
    return 0;
}

static double neutral_after(const char *cmd, int cmd_duty, int neutral, double wait_ms,
                            int *early)
{
    avr_cycle_count_t t_end;
    exchange(cmd, &t_end);
    run_ms(wait_ms);
    int found;
    /* from 5 ms on: the pulse in flight when the command lands may still be the old duty */
    avr_cycle_count_t tn = first_pulse_of(t_end + MS(5), neutral, &found);
    if (!found)
        return -1;
    /* before neutral, every full pulse must still be the commanded duty */
    double want = (double)((cmd_duty * 256 + 127) / 255) * 128.0;
    *early = 0;
    for (size_t i = 0; i + 1 < n_edges; i++) {
        if (edge_t[i] < t_end + MS(5) || edge_t[i + 1] >= tn || edge_v[i] != 1)
            continue;
        double w = (double)(edge_t[i + 1] - edge_t[i]);
        if (w < want * 0.99 || w > want * 1.01)
            (*early)++;
    }
    return (double)(tn - t_end) / 16000.0;
}

static int sta_timeouts(void)
{
    const char *r = exchange(mk("STA"), NULL);
    int duty, to, bad;
    if (sscanf(r, "$STA,%d,%d,%d*", &duty, &to, &bad) != 3)
        return -1;
    return to;
}

static void test_watchdog(void)
{
    printf("command watchdog (timings from the end of the last command byte on the wire):\n");
    sim_reset();
    run_ms(300);
    check(sta_timeouts() == 0, "power-on, 300 ms silence: no timeout counted (disarmed)");
    int early;
    double ms = neutral_after(mk("PWM,200"), 200, 128, 300, &early);
    check(ms >= 250.0 && ms <= 260.0 && early == 0,
          "default: $PWM,200 then silence -> neutral 128 on the pin after %.2f ms "
          "(want 250..260), %d wrong pulses before", ms, early);
    check(sta_timeouts() == 1, "one timeout counted");
    run_ms(300);
    check(sta_timeouts() == 1, "still one timeout after more silence (once per expiry)");
    exchange(mk("CFG,60,100"), NULL);
    ms = neutral_after(mk("PWM,10"), 10, 60, 150, &early);
    check(ms >= 100.0 && ms <= 110.0 && early == 0,
          "$CFG,60,100: $PWM,10 then silence -> neutral 60 after %.2f ms (want 100..110)", ms);
    check(sta_timeouts() == 2, "second timeout counted");
    /* $PNG / $STA do not feed it */
    exchange(mk("CFG,128,250"), NULL);
    avr_cycle_count_t t_end;
    exchange(mk("PWM,30"), &t_end);
    for (int i = 0; i < 10; i++) {
        run_ms(15);
        exchange(mk("PNG"), NULL);
        exchange(mk("STA"), NULL);
    }
    run_ms(150);
    int found;
    avr_cycle_count_t tn = first_pulse_of(t_end + MS(5), 128, &found);
    ms = found ? (double)(tn - t_end) / 16000.0 : -1;
    check(found && ms >= 250.0 && ms <= 260.0,
          "$PNG/$STA polling does not feed the watchdog: neutral after %.2f ms", ms);
}

/* ---- 4. hardware watchdog ---- */
static void test_hw_watchdog(void)
{
    printf("hardware watchdog:\n");
    sim_reset();
    run_ms(5);
    uint8_t wdtcsr = avr->data[0x60]; /* WDTCSR */
    check((wdtcsr & 0x08) != 0, "WDT enabled by the firmware (WDTCSR = 0x%02X, WDE set)", wdtcsr);
    run_ms(1000); /* 8 x the 120 ms WDT period */
    const char *r = exchange(mk("PNG"), NULL);
    unsigned long up = 0;
    char ver[16];
    int ok = sscanf(r, "$PON,%15[^,],%lu*", ver, &up) == 2;
    check(ok && up >= 1000 && up < 1100 && checksum_ok(r),
          "no WDT reset during 1 s idle: %s (uptime %lu ms)", r, up);
}

int main(int argc, char **argv)
{
    if (argc < 3) {
        fprintf(stderr, "usage: %s firmware.elf protocol-golden.txt\n", argv[0]);
        return 2;
    }
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(argv[1], &fw) != 0) {
        fprintf(stderr, "cannot read %s\n", argv[1]);
        return 2;
    }
    strcpy(fw.mmcu, "atmega328p");
    fw.frequency = 16000000;
    avr = avr_make_mcu_by_name(fw.mmcu);
    if (!avr) {
        fprintf(stderr, "simavr has no atmega328p core\n");
        return 2;
    }
    avr_init(avr);
    avr->log = LOG_ERROR;
    avr_load_firmware(avr, &fw);

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)AVR_UART_FLAG_STDIO;
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart_out_cb, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 3), pd3_cb, NULL);

    run_ms(1); /* boot */
    test_golden(argv[2]);
    sim_reset();
    run_ms(1);
    test_pwm();
    test_watchdog();
    test_hw_watchdog();
    printf("%d passed, %d failed\n", g_pass, g_fail);
    return g_fail ? 1 : 0;
}
