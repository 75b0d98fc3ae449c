/*
 * rowsight-ecu hitch PWM firmware: portable logic (no AVR headers).
 *
 * Everything here builds on the host (gcc + sanitizers, tests/) and on the
 * AVR (board/avr328p.c). Time is an argument: every entry point takes the
 * current millisecond count, so tests drive a fake clock.
 * The protocol is described in ../PROTOCOL.md.
 */
#ifndef FW_H
#define FW_H

#include <stddef.h>
#include <stdint.h>

#define FW_VERSION "0.1.0"

#define FW_LINE_MAX 32u            /* max chars of a line, '$' .. last checksum digit */
#define FW_REPLY_MAX 40u           /* max reply incl. "*HH\r\n" and NUL */

#define FW_NEUTRAL_DEFAULT 128u
#define FW_TIMEOUT_DEFAULT_MS 250u
#define FW_TIMEOUT_MIN_MS 50u
#define FW_TIMEOUT_MAX_MS 2000u

typedef struct {
    /* output */
    uint8_t duty;            /* 0..255 currently commanded on the pin */
    uint8_t neutral;         /* duty used on $NEU and on command timeout */
    uint16_t timeout_ms;     /* command watchdog period */
    /* command watchdog */
    uint8_t armed;           /* 1 after a feeding command, until it expires */
    uint32_t last_cmd_ms;    /* time of the last feeding command */
    /* counters (saturate at 65535) */
    uint16_t timeouts;
    uint16_t bad_lines;
    /* line assembler */
    char line[FW_LINE_MAX + 1];
    uint8_t len;
    uint8_t overflow;        /* current line went past FW_LINE_MAX */
} fw_state_t;

/* Power-on state: duty = neutral = 128, timeout 250 ms, watchdog disarmed. */
void fw_init(fw_state_t *st);

/*
 * Feed one received byte. When it completes a line, the reply (always
 * "$...*HH\r\n", NUL-terminated) is written to out (at least FW_REPLY_MAX
 * bytes) and its length returned; otherwise 0 is returned.
 */
size_t fw_rx_byte(fw_state_t *st, char c, uint32_t now_ms, char *out);

/*
 * Process a whole line (without CR/LF). Same reply contract as fw_rx_byte.
 * Lines longer than FW_LINE_MAX get $NAK,LONG.
 */
size_t fw_handle_line(fw_state_t *st, const char *line, size_t len, uint32_t now_ms,
                      char *out);

/*
 * Command watchdog: call often (every ms tick). When the watchdog is armed and
 * no feeding command arrived for timeout_ms, the duty goes to neutral, one
 * timeout is counted and the watchdog disarms. Returns 1 on that expiry.
 */
int fw_tick(fw_state_t *st, uint32_t now_ms);

/* XOR of the bytes in s[0..len). */
uint8_t fw_checksum(const char *s, size_t len);

/*
 * Wrap a payload (without '$' and '*') into "$<payload>*HH\r\n" in out
 * (FW_REPLY_MAX bytes). Returns the length, 0 if it does not fit.
 */
size_t fw_frame(const char *payload, char *out);

/*
 * Timer compare value for a duty in 1..254 for an 8-bit fast-PWM timer in
 * non-inverting mode, whose high time is (OCR + 1) / 256 of the period:
 * picks OCR so that (OCR + 1) / 256 is closest to duty / 255 (error <= 0.2 %).
 * Duty 0 and 255 are not PWM (the board drives the pin constantly low/high).
 */
uint8_t fw_duty_to_ocr(uint8_t duty);

#endif
