/*
 * Host unit tests for the portable firmware logic (src/fw.c).
 * Built with gcc -Wall -Wextra -Werror -fsanitize=address,undefined by
 * `make host-test`. Usage: host_test path/to/protocol-golden.txt
 * Time is a fake clock: every call gets now_ms explicitly.
 */
#include "../src/fw.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int g_pass, g_fail;

#define CHECK(cond, ...)                                                            \
    do {                                                                            \
        if (cond) {                                                                 \
            g_pass++;                                                               \
        } else {                                                                    \
            g_fail++;                                                               \
            fprintf(stderr, "FAIL %s:%d: %s: ", __FILE__, __LINE__, #cond);         \
            fprintf(stderr, __VA_ARGS__);                                           \
            fputc('\n', stderr);                                                    \
        }                                                                           \
    } while (0)

/* Send a line (terminator appended) byte by byte; return the reply without CRLF. */
static char g_reply[FW_REPLY_MAX + 8];
static const char *send_raw(fw_state_t *st, const char *bytes, size_t n, uint32_t now)
{
    char out[FW_REPLY_MAX];
    g_reply[0] = '\0';
    int replies = 0;
    for (size_t i = 0; i < n; i++) {
        size_t r = fw_rx_byte(st, bytes[i], now, out);
        if (r) {
            replies++;
            CHECK(r >= 2 && out[r - 2] == '\r' && out[r - 1] == '\n', "reply not CRLF: %s", out);
            CHECK(strlen(out) == r, "length %zu vs strlen %zu", r, strlen(out));
            memcpy(g_reply, out, r - 2);
            g_reply[r - 2] = '\0';
        }
    }
    CHECK(replies <= 1, "%d replies to one line", replies);
    return g_reply;
}

static const char *send(fw_state_t *st, const char *line, uint32_t now)
{
    char buf[256];
    snprintf(buf, sizeof buf, "%s\r\n", line);
    return send_raw(st, buf, strlen(buf), now);
}

/* Build "$payload*HH" with a correct checksum. */
static const char *mk(const char *payload)
{
    static char buf[128];
    unsigned ck = 0;
    for (const char *p = payload; *p; p++)
        ck ^= (unsigned char)*p;
    snprintf(buf, sizeof buf, "$%s*%02X", payload, ck);
    return buf;
}

#define EXPECT_REPLY(st, line, now, want)                                            \
    do {                                                                            \
        const char *got_ = send((st), (line), (now));                               \
        CHECK(strcmp(got_, mk(want)) == 0, "sent %s: got '%s', want '%s'", (line),  \
              got_, mk(want));                                                      \
    } while (0)

/* Does "$...*HH" carry a correct upper-case checksum? */
static int checksum_ok(const char *s)
{
    size_t n = strlen(s);
    if (n < 4 || s[0] != '$' || s[n - 3] != '*')
        return 0;
    char hh[3];
    snprintf(hh, sizeof hh, "%02X", fw_checksum(s + 1, n - 4));
    return s[n - 2] == hh[0] && s[n - 1] == hh[1];
}

static void test_checksum(void)
{
    CHECK(fw_checksum("", 0) == 0, "empty");
    CHECK(fw_checksum("PWM,90", 6) == 0x6F, "PWM,90 -> %02X", fw_checksum("PWM,90", 6));
    /* a classic NMEA sentence */
    const char *gga = "GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,";
    CHECK(fw_checksum(gga, strlen(gga)) == 0x47, "GPGGA -> %02X", fw_checksum(gga, strlen(gga)));
    char out[FW_REPLY_MAX];
    size_t n = fw_frame("ACK,CFG", out);
    CHECK(n == strlen("$ACK,CFG*xx\r\n") && strcmp(out, "$ACK,CFG*27\r\n") == 0, "frame: %s", out);
    char big[FW_REPLY_MAX];
    memset(big, 'A', sizeof big - 1);
    big[sizeof big - 1] = '\0';
    CHECK(fw_frame(big, out) == 0, "over-long payload must not be framed");
}

static void test_power_on(void)
{
    fw_state_t st;
    fw_init(&st);
    CHECK(st.duty == 128 && st.neutral == 128 && st.timeout_ms == 250, "power-on state");
    CHECK(st.timeouts == 0 && st.bad_lines == 0 && !st.armed, "power-on counters");
    /* disarmed at power-on: no timeout is counted however long the silence */
    CHECK(fw_tick(&st, 100000) == 0 && st.timeouts == 0, "no timeout before first command");
}

static void test_every_nak(void)
{
    fw_state_t st;
    fw_init(&st);
    EXPECT_REPLY(&st, mk("PWM,77"), 0, "ACK,77");
    /* raw lines, or payloads (raw = 0) that get a correct checksum */
    const struct { int raw; const char *text; const char *want; } cases[] = {
        {1, "$PWM,77*00", "NAK,CHK"},
        {0, "FOO", "NAK,TYPE"},
        {0, "PWM,256", "NAK,RANGE"},
        {0, "CFG,1,49", "NAK,RANGE"},
        {0, "PWM,x", "NAK,FMT"},
        {1, "$PWM,77", "NAK,FMT"},
        {1, "garbage", "NAK,FMT"},
        {1, "$PWM,00000000000000000000000000077*00", "NAK,LONG"},
    };
    for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {
        char line[128];
        snprintf(line, sizeof line, "%s", cases[i].raw ? cases[i].text : mk(cases[i].text));
        EXPECT_REPLY(&st, line, 10, cases[i].want);
        CHECK(st.duty == 77 && st.neutral == 128 && st.timeout_ms == 250,
              "NAK changed state after %s", line);
        CHECK(st.bad_lines == i + 1, "bad_lines %u after %zu NAKs", st.bad_lines, i + 1);
        CHECK(st.last_cmd_ms == 0, "NAK fed the watchdog (%s)", line);
    }
}

static void test_line_handling(void)
{
    fw_state_t st;
    fw_init(&st);
    /* LF only, CR only, and empty lines give no reply */
    char buf[64];
    snprintf(buf, sizeof buf, "%s\n", mk("PWM,5"));
    CHECK(strcmp(send_raw(&st, buf, strlen(buf), 0), mk("ACK,5")) == 0, "LF-only: %s", g_reply);
    snprintf(buf, sizeof buf, "%s\r", mk("PWM,6"));
    CHECK(strcmp(send_raw(&st, buf, strlen(buf), 0), mk("ACK,6")) == 0, "CR-only: %s", g_reply);
    CHECK(strcmp(send_raw(&st, "\r\n\r\n\n", 5, 0), "") == 0, "empty lines answered");
    CHECK(st.bad_lines == 0, "empty lines counted as bad");
    /* a too-long line then a good one: the device recovers on the next line */
    char lng[200];
    memset(lng, '7', sizeof lng - 1);
    lng[0] = '$';
    lng[sizeof lng - 1] = '\0';
    EXPECT_REPLY(&st, lng, 0, "NAK,LONG");
    EXPECT_REPLY(&st, mk("PWM,8"), 0, "ACK,8");
    /* 32 characters is accepted by the framer, 33 is LONG */
    char l32[40], l33[40];
    snprintf(l32, sizeof l32, "%s", mk("PWM,000000000000000000000001"));
    snprintf(l33, sizeof l33, "%s", mk("PWM,0000000000000000000000001"));
    CHECK(strlen(l32) == 32 && strlen(l33) == 33, "lengths %zu %zu", strlen(l32), strlen(l33));
    EXPECT_REPLY(&st, l32, 0, "NAK,FMT");
    EXPECT_REPLY(&st, l33, 0, "NAK,LONG");
    /* NUL and high bytes inside a line: no crash, checksum covers them */
    const char raw[] = {'$', 'P', 'W', 'M', ',', '\0', (char)0xFF, '*', '0', '0', '\n'};
    send_raw(&st, raw, sizeof raw, 0);
    CHECK(strcmp(g_reply, mk("NAK,CHK")) == 0, "binary line: %s", g_reply);
    const char raw2[] = {'$', 'P', 'W', 'M', ',', '\0', (char)0xFF, '*', '9', '9', '\n'};
    send_raw(&st, raw2, sizeof raw2, 0); /* 'P'^'W'^'M'^','^0^0xFF = 0x99: valid frame */
    CHECK(strcmp(g_reply, mk("NAK,FMT")) == 0, "binary field: %s", g_reply);
    CHECK(st.duty == 8, "duty %u", st.duty);
    /* bad_lines saturates */
    st.bad_lines = UINT16_MAX - 1;
    send(&st, "x", 0);
    send(&st, "x", 0);
    CHECK(st.bad_lines == UINT16_MAX, "saturation: %u", st.bad_lines);
    /* uptime is the clock value, full 32 bits */
    EXPECT_REPLY(&st, mk("PNG"), 4294967295u, "PON," FW_VERSION ",4294967295");
    EXPECT_REPLY(&st, mk("STA"), 0, "STA,8,0,65535");
}

static void test_watchdog(void)
{
    fw_state_t st;
    fw_init(&st);
    const uint32_t t0 = 1000;
    EXPECT_REPLY(&st, mk("PWM,200"), t0, "ACK,200");
    for (uint32_t t = t0; t <= t0 + 250; t++)
        CHECK(fw_tick(&st, t) == 0, "expired early at +%u ms", t - t0);
    CHECK(st.duty == 200, "duty %u before expiry", st.duty);
    CHECK(fw_tick(&st, t0 + 251) == 1, "no expiry at +251 ms");
    CHECK(st.duty == 128 && st.timeouts == 1, "after expiry duty %u timeouts %u", st.duty,
          st.timeouts);
    /* counted once per expiry */
    for (uint32_t t = t0 + 252; t < t0 + 5000; t += 7)
        CHECK(fw_tick(&st, t) == 0 && st.timeouts == 1, "counted again at %u", t);
    EXPECT_REPLY(&st, mk("STA"), t0 + 5000, "STA,128,1,0");

    /* $PNG, $STA and bad lines do not feed the watchdog */
    const uint32_t t1 = 10000;
    EXPECT_REPLY(&st, mk("PWM,10"), t1, "ACK,10");
    EXPECT_REPLY(&st, mk("PNG"), t1 + 100, "PON," FW_VERSION ",10100");
    EXPECT_REPLY(&st, mk("STA"), t1 + 200, "STA,10,1,0");
    EXPECT_REPLY(&st, "$PWM,1*00", t1 + 240, "NAK,CHK");
    CHECK(fw_tick(&st, t1 + 250) == 0, "early");
    CHECK(fw_tick(&st, t1 + 251) == 1 && st.duty == 128 && st.timeouts == 2, "PNG/STA/NAK fed it");

    /* $NEU and $CFG feed it; $CFG sets the timeout and the neutral used next */
    const uint32_t t2 = 20000;
    EXPECT_REPLY(&st, mk("PWM,10"), t2, "ACK,10");
    EXPECT_REPLY(&st, mk("NEU"), t2 + 200, "ACK,128");
    CHECK(fw_tick(&st, t2 + 251) == 0, "NEU did not feed");
    CHECK(fw_tick(&st, t2 + 451) == 1 && st.timeouts == 3, "NEU expiry");
    EXPECT_REPLY(&st, mk("PWM,10"), t2 + 500, "ACK,10");
    EXPECT_REPLY(&st, mk("CFG,90,50"), t2 + 700, "ACK,CFG");
    CHECK(st.duty == 10, "CFG changed the duty");
    CHECK(fw_tick(&st, t2 + 750) == 0, "CFG timeout 50: early");
    CHECK(fw_tick(&st, t2 + 751) == 1 && st.duty == 90 && st.timeouts == 4, "CFG 50 ms expiry");
    EXPECT_REPLY(&st, mk("CFG,255,2000"), t2 + 1000, "ACK,CFG");
    EXPECT_REPLY(&st, mk("PWM,3"), t2 + 1000, "ACK,3");
    CHECK(fw_tick(&st, t2 + 3000) == 0, "2000: early");
    CHECK(fw_tick(&st, t2 + 3001) == 1 && st.duty == 255, "2000 ms expiry");

    /* the millisecond counter wraps after 49.7 days */
    fw_init(&st);
    const uint32_t tw = UINT32_MAX - 100u;
    EXPECT_REPLY(&st, mk("PWM,1"), tw, "ACK,1");
    CHECK(fw_tick(&st, tw + 250u) == 0, "wrap: early"); /* wraps to 149 */
    CHECK(fw_tick(&st, tw + 251u) == 1 && st.duty == 128, "wrap: no expiry");

    /* timeouts saturate */
    st.timeouts = UINT16_MAX;
    EXPECT_REPLY(&st, mk("PWM,1"), 0, "ACK,1");
    CHECK(fw_tick(&st, 1000) == 1 && st.timeouts == UINT16_MAX, "timeouts %u", st.timeouts);
}

static void test_duty_to_ocr(void)
{
    for (unsigned d = 1; d <= 254; d++) {
        unsigned ocr = fw_duty_to_ocr((uint8_t)d);
        double got = (ocr + 1) / 256.0, want = d / 255.0;
        CHECK(got - want < 0.5 / 256 + 1e-9 && want - got < 0.5 / 256 + 1e-9,
              "duty %u -> ocr %u (%.4f vs %.4f)", d, ocr, got, want);
        if (d > 1)
            CHECK(ocr >= fw_duty_to_ocr((uint8_t)(d - 1)), "not monotonic at %u", d);
    }
    CHECK(fw_duty_to_ocr(1) == 0 && fw_duty_to_ocr(254) == 254 && fw_duty_to_ocr(128) == 128,
          "edges %u %u %u", fw_duty_to_ocr(1), fw_duty_to_ocr(254), fw_duty_to_ocr(128));
}

/* Run the shared golden file with a frozen clock. */
static void test_golden(const char *path)
{
    FILE *f = fopen(path, "r");
    CHECK(f != NULL, "cannot open %s", path);
    if (!f)
        return;
    fw_state_t st;
    fw_init(&st);
    char line[512], pending[512] = "";
    int have_pending = 0, lineno = 0, exchanges = 0;
    const uint32_t now = 1234;
    while (fgets(line, sizeof line, f)) {
        lineno++;
        line[strcspn(line, "\r\n")] = '\0';
        if (line[0] == '#' || line[0] == '\0')
            continue;
        if (strncmp(line, "> ", 2) == 0) {
            CHECK(!have_pending, "%s:%d: '>' without a '<' before it", path, lineno);
            send(&st, line + 2, now);
            snprintf(pending, sizeof pending, "%s", g_reply);
            have_pending = 1;
        } else if (strncmp(line, "< ", 2) == 0) {
            CHECK(have_pending, "%s:%d: '<' without '>'", path, lineno);
            const char *want = line + 2;
            size_t wl = strlen(want);
            if (wl >= 3 && strcmp(want + wl - 3, "...") == 0) {
                CHECK(strncmp(pending, want, wl - 3) == 0, "%s:%d: got '%s', want prefix '%.*s'",
                      path, lineno, pending, (int)(wl - 3), want);
            } else {
                CHECK(checksum_ok(want), "%s:%d: golden reply has a bad checksum", path, lineno);
                CHECK(strcmp(pending, want) == 0, "%s:%d: got '%s', want '%s'", path, lineno,
                      pending, want);
            }
            CHECK(checksum_ok(pending), "%s:%d: reply '%s' checksum", path, lineno, pending);
            have_pending = 0;
            exchanges++;
        } else if (strcmp(line, "= reset") == 0) {
            fw_init(&st);
        } else {
            CHECK(0, "%s:%d: unknown golden line '%s'", path, lineno, line);
        }
    }
    fclose(f);
    CHECK(!have_pending, "golden ends with an unanswered '>'");
    CHECK(exchanges >= 60, "only %d golden exchanges", exchanges);
    printf("golden: %d exchanges checked\n", exchanges);
}

int main(int argc, char **argv)
{
    test_checksum();
    test_power_on();
    test_every_nak();
    test_line_handling();
    test_watchdog();
    test_duty_to_ocr();
    test_golden(argc > 1 ? argv[1] : "protocol-golden.txt");
    printf("%d passed, %d failed\n", g_pass, g_fail);
    return g_fail ? 1 : 0;
}
