/*
 * harness: run the ruan_driver sketch on a simulated ATmega328P (simavr),
 * its UART on a pseudo-terminal, for firmware-in-the-loop tests.
 *
 *   harness FIRMWARE.elf [--speed S] [--link PATH]
 *
 * --speed S   simulated seconds per wall second (default 1: real time, so the
 *             host's wall-clock timeouts mean what they say; 0 = as fast as
 *             simavr goes, about 6.5x real time on this kind of machine).
 * --link PATH a symlink made to point at the pty (simavr's own fixed
 *             /tmp/simavr-uart0 collides between parallel runs).
 *
 * stdout, one event per line, times in simulated seconds since reset:
 *   PTY /dev/pts/N          the UART's pty (first line)
 *   P D3 1 0.123456         pin D3 (port D, bit 3) changed to 1
 *   R 0.123456              a '\n' entered the UART from the host
 *   T 0.123456              a '\n' left the UART toward the host
 *   UART ubrr=16 u2x=1      the baud registers, once, 50 ms after reset
 *   TIME 0.100000           every 0.1 simulated second, so a reader knows "now"
 *   EXIT state=N t          the core stopped (N: simavr cpu state) -> exit 3
 *
 * Built by ruanvision/hardware/simavr.py into firmware/build/ with
 *   cc -O2 harness.c -I/usr/include/simavr -I/usr/include/simavr/parts \
 *      -lsimavrparts -lsimavr -lelf -lpthread -lutil
 */

#include <errno.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <time.h>
#include <unistd.h>

#include "avr_extint.h"
#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "uart_pty.h"

#define F_CPU_HZ 16000000UL
#define UCSR0A 0xC0
#define UBRR0L 0xC4
#define UBRR0H 0xC5

static avr_t *avr;
static uart_pty_t uart_pty;
static volatile sig_atomic_t stop_requested;

static double sim_seconds(void) { return (double)avr->cycle / (double)avr->frequency; }

static double wall_seconds(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static void on_pin(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  intptr_t id = (intptr_t)param;
  printf("P %c%d %u %.6f\n", (char)(id >> 8), (int)(id & 0xff), value ? 1u : 0u, sim_seconds());
}

static void on_uart_in(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  (void)param;
  if ((value & 0xff) == '\n') printf("R %.6f\n", sim_seconds());
}

static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  (void)param;
  if ((value & 0xff) == '\n') printf("T %.6f\n", sim_seconds());
}

static void on_signal(int sig) {
  (void)sig;
  stop_requested = 1;
}

static void watch_port(char port, int first, int last) {
  for (int bit = first; bit <= last; bit++) {
    avr_irq_t *irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(port), IOPORT_IRQ_PIN0 + bit);
    avr_irq_register_notify(irq, on_pin, (void *)(intptr_t)((port << 8) | bit));
  }
}

int main(int argc, char **argv) {
  const char *elf = NULL, *link = NULL;
  double speed = 1.0;
  for (int i = 1; i < argc; i++) {
    if (!strcmp(argv[i], "--speed") && i + 1 < argc) {
      speed = atof(argv[++i]);
    } else if (!strcmp(argv[i], "--link") && i + 1 < argc) {
      link = argv[++i];
    } else if (argv[i][0] != '-' && !elf) {
      elf = argv[i];
    } else {
      fprintf(stderr, "usage: %s FIRMWARE.elf [--speed S] [--link PATH]\n", argv[0]);
      return 2;
    }
  }
  if (!elf) {
    fprintf(stderr, "usage: %s FIRMWARE.elf [--speed S] [--link PATH]\n", argv[0]);
    return 2;
  }
  setvbuf(stdout, NULL, _IOLBF, 0);
  // Die with the process that started us: a killed test must not leave a chip running.
  prctl(PR_SET_PDEATHSIG, SIGTERM);
  if (getppid() == 1) return 2;

  elf_firmware_t fw;
  memset(&fw, 0, sizeof fw);
  if (elf_read_firmware(elf, &fw) != 0) {
    fprintf(stderr, "harness: cannot read %s\n", elf);
    return 2;
  }
  // Arduino ELFs carry no .mmcu section: say what the UNO is.
  strcpy(fw.mmcu, "atmega328p");
  fw.frequency = F_CPU_HZ;
  avr = avr_make_mcu_by_name(fw.mmcu);
  if (!avr) {
    fprintf(stderr, "harness: simavr has no %s core\n", fw.mmcu);
    return 2;
  }
  avr_init(avr);
  avr_load_firmware(avr, &fw);
  avr->frequency = F_CPU_HZ;
  // simavr 1.6 keeps polling INT0/INT1 level triggering otherwise: 1.2x -> ~6.5x real time.
  avr_extint_set_strict_lvl_trig(avr, EXTINT_IRQ_OUT_INT0, 0);
  avr_extint_set_strict_lvl_trig(avr, EXTINT_IRQ_OUT_INT1, 0);

  uart_pty_init(avr, &uart_pty);
  uart_pty_connect(&uart_pty, '0');
  printf("PTY %s\n", uart_pty.port[0].slavename);
  if (link) {
    char tmp[4096];
    snprintf(tmp, sizeof tmp, "%s.new", link);
    unlink(tmp);
    if (symlink(uart_pty.port[0].slavename, tmp) != 0 || rename(tmp, link) != 0) {
      fprintf(stderr, "harness: cannot link %s: %s\n", link, strerror(errno));
      return 2;
    }
  }

  watch_port('B', 0, 5);  // D8-D13
  watch_port('C', 0, 5);  // A0-A5
  watch_port('D', 2, 7);  // D2-D7 (D0/D1 are the UART)
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT), on_uart_in,
                          NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), on_uart_out,
                          NULL);

  struct sigaction sa;
  memset(&sa, 0, sizeof sa);
  sa.sa_handler = on_signal;
  sigaction(SIGTERM, &sa, NULL);
  sigaction(SIGINT, &sa, NULL);
  signal(SIGPIPE, SIG_IGN);

  double wall0 = wall_seconds();
  double next_tick = 0.1;
  int baud_reported = 0;
  while (!stop_requested) {
    for (int k = 0; k < 4000; k++) {
      int state = avr_run(avr);
      if (state == cpu_Done || state == cpu_Crashed) {
        printf("EXIT state=%d %.6f\n", state, sim_seconds());
        fflush(stdout);
        _exit(3);  // not uart_pty_stop(): it hangs in pthread_join in simavr 1.6
      }
    }
    double sim = sim_seconds();
    if (!baud_reported && sim >= 0.05) {
      baud_reported = 1;
      unsigned ubrr = avr->data[UBRR0L] | ((avr->data[UBRR0H] & 0x0f) << 8);
      printf("UART ubrr=%u u2x=%u\n", ubrr, (avr->data[UCSR0A] >> 1) & 1u);
    }
    if (sim >= next_tick) {
      printf("TIME %.6f\n", sim);
      next_tick += 0.1;
    }
    if (speed > 0) {
      // Throttle: never run ahead of wall time x speed.
      double ahead = sim / speed - (wall_seconds() - wall0);
      if (ahead > 0.0005) {
        struct timespec ts = {(time_t)ahead, (long)((ahead - (double)(time_t)ahead) * 1e9)};
        nanosleep(&ts, NULL);
      }
    }
  }
  fflush(stdout);
  _exit(0);
}
