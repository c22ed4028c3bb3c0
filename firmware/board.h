/* Reference board firmware, protocol core (docs/serial_protocol.md, version 1.0).
 *
 * Hardware-free: the platform (main_avr.c, or test_board.c on a PC) feeds received bytes, the time
 * and ADC readings in, and implements the hw_* hooks below. Everything the spec asks of the board is
 * here: COBS/CRC framing, HELLO/SET_VALVES/HEARTBEAT/CONFIGURE, NACK codes, the watchdog (section 6),
 * STATUS on every flag change and at least once per second, SAMPLE frames that never go out partial.
 */
#ifndef SPANMORPH_BOARD_H
#define SPANMORPH_BOARD_H

#include <stdint.h>

#define PROTO_MAJOR 1
#define PROTO_MINOR 0
#define MAX_PAYLOAD 64
#define MAX_ENCODED 69 /* COBS-encoded frame without its delimiter */
#define N_VALVES 2     /* = joints = pots (shoulder, elbow) */
#define N_PRESSURES 4  /* shoulder_A, shoulder_B, elbow_A, elbow_B */
#define ADC_BITS 10

enum { T_HELLO = 0x01, T_SET_VALVES = 0x02, T_HEARTBEAT = 0x03, T_CONFIGURE = 0x04,
       T_HELLO_ACK = 0x81, T_SAMPLE = 0x82, T_STATUS = 0x83, T_ACK = 0x84, T_NACK = 0x85 };
enum { F_WATCHDOG_TRIPPED = 0x01, F_VALVES_CENTRED = 0x02, F_ADC_FAULT = 0x04, F_CONNECTED = 0x08,
       F_SAMPLE_OVERRUN = 0x10 };
enum { NACK_BAD_LENGTH = 1, NACK_OUT_OF_RANGE = 2, NACK_UNKNOWN_TYPE = 3, NACK_NOT_CONNECTED = 4 };

typedef struct {
    uint8_t counts[N_VALVES];  /* driven now */
    uint8_t centre[N_VALVES];  /* the 5 V counts (the host's dac.valve_centre code), also for the watchdog */
    uint16_t flags;
    uint16_t rx_crc_errors, rx_frame_errors, watchdog_trips, samples_dropped;
    uint8_t connected;
    uint16_t rate_hz;
    uint16_t watchdog_ms;
    uint32_t sample_seq;
    uint8_t seq;               /* next frame's sequence number */
    uint8_t rx[MAX_ENCODED];   /* the frame being received */
    uint8_t rx_len;
    uint8_t discarding;        /* a frame grew too long: drop up to the next delimiter */
    uint8_t armed;             /* the watchdog runs: a valid host frame arrived since the last trip */
    uint32_t fed_ms;
    uint32_t status_ms;
    uint32_t firmware_id;
    uint32_t baudrate;
} board_t;

/* Platform hooks. */
uint16_t hw_tx_free(void);                         /* bytes free in the UART transmit buffer */
void hw_tx(const uint8_t *data, uint8_t len);      /* queue bytes (hw_tx_free() was checked) */
void hw_valves(const uint8_t counts[N_VALVES]);    /* drive the PWM outputs now */
void hw_rate(uint16_t hz);                         /* sample timer: this rate from its next period */

uint16_t crc16_ccitt(const uint8_t *data, uint8_t len);
uint8_t cobs_encode(const uint8_t *in, uint8_t len, uint8_t *out);
int cobs_decode(const uint8_t *in, uint8_t len, uint8_t *out); /* -1: not a COBS encoding */

/* At reset: the valves are centred first (call before the UART is enabled), then a 0x00 and STATUS. */
void board_boot(board_t *b, const uint8_t centre[N_VALVES], uint32_t firmware_id, uint32_t baudrate,
                uint32_t now_ms);
void board_rx(board_t *b, uint8_t byte, uint32_t now_ms);  /* one received byte */
void board_poll(board_t *b, uint32_t now_ms);              /* watchdog and periodic STATUS */
/* One sample period's readings, taken from t_us (board clock) on. */
void board_sample(board_t *b, uint32_t t_us, const uint16_t pots[N_VALVES],
                  const uint16_t pressures[N_PRESSURES], uint32_t now_ms);
void board_adc_fault(board_t *b, uint8_t fault, uint32_t now_ms);  /* a conversion timed out, or not */
void board_sample_late(board_t *b, uint32_t now_ms);  /* a sample period passed before its readings */

#endif
