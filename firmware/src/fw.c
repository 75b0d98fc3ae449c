/*
 * rowsight-ecu hitch PWM firmware: portable logic. See fw.h and ../PROTOCOL.md.
 * No AVR headers, no printf (flash on the ATmega328P is small).
 */
#include "fw.h"

#include <string.h>

enum cmd_type { CMD_PWM, CMD_NEU, CMD_CFG, CMD_PNG, CMD_STA };

static const struct {
    const char *name;
    uint8_t nfields;
} k_cmds[] = {
    [CMD_PWM] = {"PWM", 1}, [CMD_NEU] = {"NEU", 0}, [CMD_CFG] = {"CFG", 2},
    [CMD_PNG] = {"PNG", 0}, [CMD_STA] = {"STA", 0},
};
#define N_CMDS (sizeof k_cmds / sizeof k_cmds[0])
#define MAX_FIELDS 2u

void fw_init(fw_state_t *st)
{
    memset(st, 0, sizeof *st);
    st->neutral = FW_NEUTRAL_DEFAULT;
    st->duty = FW_NEUTRAL_DEFAULT;
    st->timeout_ms = FW_TIMEOUT_DEFAULT_MS;
}

uint8_t fw_checksum(const char *s, size_t len)
{
    uint8_t x = 0;
    for (size_t i = 0; i < len; i++)
        x ^= (uint8_t)s[i];
    return x;
}

static const char k_hex[] = "0123456789ABCDEF";

size_t fw_frame(const char *payload, char *out)
{
    size_t n = strlen(payload);
    if (n + 7u > FW_REPLY_MAX) /* '$' payload '*' H H '\r' '\n' NUL */
        return 0;
    uint8_t ck = fw_checksum(payload, n);
    out[0] = '$';
    memcpy(out + 1, payload, n);
    out[n + 1] = '*';
    out[n + 2] = k_hex[ck >> 4];
    out[n + 3] = k_hex[ck & 0x0F];
    out[n + 4] = '\r';
    out[n + 5] = '\n';
    out[n + 6] = '\0';
    return n + 6;
}

/* Append decimal v to buf at *pos. */
static void put_u32(char *buf, size_t *pos, uint32_t v)
{
    char tmp[10];
    uint8_t n = 0;
    do {
        tmp[n++] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v);
    while (n)
        buf[(*pos)++] = tmp[--n];
}

static void put_str(char *buf, size_t *pos, const char *s)
{
    while (*s)
        buf[(*pos)++] = *s++;
}

static size_t reply_nak(fw_state_t *st, const char *reason, char *out)
{
    char p[16];
    size_t n = 0;
    if (st->bad_lines != UINT16_MAX)
        st->bad_lines++;
    put_str(p, &n, "NAK,");
    put_str(p, &n, reason);
    p[n] = '\0';
    return fw_frame(p, out);
}

static int hexval(char c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    if (c >= 'A' && c <= 'F')
        return c - 'A' + 10;
    return -1; /* lower case is not accepted: the protocol says upper case */
}

/* Optional '-' then 1..5 decimal digits. Returns 0 and sets *v, or -1 (FMT). */
static int parse_int(const char *s, size_t len, int32_t *v)
{
    size_t i = 0;
    int neg = 0;
    if (len > 0 && s[0] == '-') {
        neg = 1;
        i = 1;
    }
    if (len - i < 1u || len - i > 5u)
        return -1;
    int32_t x = 0;
    for (; i < len; i++) {
        if (s[i] < '0' || s[i] > '9')
            return -1;
        x = x * 10 + (s[i] - '0');
    }
    *v = neg ? -x : x;
    return 0;
}

static void feed(fw_state_t *st, uint32_t now_ms)
{
    st->last_cmd_ms = now_ms;
    st->armed = 1;
}

size_t fw_handle_line(fw_state_t *st, const char *line, size_t len, uint32_t now_ms,
                      char *out)
{
    if (len > FW_LINE_MAX)
        return reply_nak(st, "LONG", out);
    /* framing: '$' body '*' H H */
    if (len < 4u || line[0] != '$')
        return reply_nak(st, "FMT", out);
    const char *star = memchr(line, '*', len);
    if (!star || (size_t)(star - line) != len - 3u)
        return reply_nak(st, "FMT", out);
    int h = hexval(star[1]), l = hexval(star[2]);
    if (h < 0 || l < 0)
        return reply_nak(st, "FMT", out);
    const char *body = line + 1;
    size_t blen = (size_t)(star - body);
    if (fw_checksum(body, blen) != (uint8_t)(h << 4 | l))
        return reply_nak(st, "CHK", out);

    /* split body on ',' */
    const char *tok[1 + MAX_FIELDS + 1];
    size_t toklen[1 + MAX_FIELDS + 1];
    size_t ntok = 0;
    size_t start = 0;
    for (size_t i = 0; i <= blen; i++) {
        if (i == blen || body[i] == ',') {
            if (ntok == sizeof tok / sizeof tok[0])
                return reply_nak(st, "FMT", out); /* too many fields for any type */
            tok[ntok] = body + start;
            toklen[ntok] = i - start;
            ntok++;
            start = i + 1;
        }
    }

    size_t type = N_CMDS;
    for (size_t i = 0; i < N_CMDS; i++) {
        if (toklen[0] == strlen(k_cmds[i].name) &&
            memcmp(tok[0], k_cmds[i].name, toklen[0]) == 0) {
            type = i;
            break;
        }
    }
    if (type == N_CMDS)
        return reply_nak(st, "TYPE", out);
    if (ntok - 1u != k_cmds[type].nfields)
        return reply_nak(st, "FMT", out);

    int32_t v[MAX_FIELDS] = {0, 0};
    for (size_t i = 0; i < k_cmds[type].nfields; i++)
        if (parse_int(tok[1 + i], toklen[1 + i], &v[i]) != 0)
            return reply_nak(st, "FMT", out);

    char p[FW_REPLY_MAX];
    size_t n = 0;
    switch ((enum cmd_type)type) {
    case CMD_PWM:
        if (v[0] < 0 || v[0] > 255)
            return reply_nak(st, "RANGE", out);
        st->duty = (uint8_t)v[0];
        feed(st, now_ms);
        put_str(p, &n, "ACK,");
        put_u32(p, &n, st->duty);
        break;
    case CMD_NEU:
        st->duty = st->neutral;
        feed(st, now_ms);
        put_str(p, &n, "ACK,");
        put_u32(p, &n, st->duty);
        break;
    case CMD_CFG:
        if (v[0] < 0 || v[0] > 255 || v[1] < (int32_t)FW_TIMEOUT_MIN_MS ||
            v[1] > (int32_t)FW_TIMEOUT_MAX_MS)
            return reply_nak(st, "RANGE", out);
        st->neutral = (uint8_t)v[0];
        st->timeout_ms = (uint16_t)v[1];
        feed(st, now_ms);
        put_str(p, &n, "ACK,CFG");
        break;
    case CMD_PNG:
        put_str(p, &n, "PON," FW_VERSION ",");
        put_u32(p, &n, now_ms);
        break;
    case CMD_STA:
        put_str(p, &n, "STA,");
        put_u32(p, &n, st->duty);
        p[n++] = ',';
        put_u32(p, &n, st->timeouts);
        p[n++] = ',';
        put_u32(p, &n, st->bad_lines);
        break;
    }
    p[n] = '\0';
    return fw_frame(p, out);
}

size_t fw_rx_byte(fw_state_t *st, char c, uint32_t now_ms, char *out)
{
    if (c == '\r' || c == '\n') {
        size_t r = 0;
        if (st->overflow)
            r = fw_handle_line(st, st->line, FW_LINE_MAX + 1u, now_ms, out);
        else if (st->len > 0)
            r = fw_handle_line(st, st->line, st->len, now_ms, out);
        st->len = 0;
        st->overflow = 0;
        return r; /* empty lines (e.g. the LF of CRLF) are ignored */
    }
    if (st->len < FW_LINE_MAX)
        st->line[st->len++] = c;
    else
        st->overflow = 1;
    return 0;
}

int fw_tick(fw_state_t *st, uint32_t now_ms)
{
    /* strictly greater: with a 1 ms tick counter the real silence is then
     * >= timeout_ms and < timeout_ms + 1 ms; wraps safely (unsigned). */
    if (st->armed && (uint32_t)(now_ms - st->last_cmd_ms) > st->timeout_ms) {
        st->duty = st->neutral;
        if (st->timeouts != UINT16_MAX)
            st->timeouts++;
        st->armed = 0;
        return 1;
    }
    return 0;
}

uint8_t fw_duty_to_ocr(uint8_t duty)
{
    if (duty == 0)
        return 0;
    uint16_t high = (uint16_t)(((uint32_t)duty * 256u + 127u) / 255u); /* ticks high, 1..256 */
    if (high > 256u)
        high = 256u;
    return (uint8_t)(high - 1u);
}
