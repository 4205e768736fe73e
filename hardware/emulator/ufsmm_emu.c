/*
 * ufsmm_emu: run an AVR firmware ELF in simavr with USART0 bridged to a pseudo-terminal.
 *
 *   ufsmm_emu [-m atmega2560] [-f 16000000] [-l LINK] [-x] firmware.elf
 *
 * Prints "PTY /dev/pts/N" on stdout (then flushes) once the pty exists; pyserial opens that
 * path like any serial port. -l also makes a symlink LINK -> pty. Simulated time is paced to
 * wall-clock time (the firmware's 200 ms watchdog must mean 200 ms to a real-time host);
 * -x runs flat out instead. Exits on SIGTERM/SIGINT/SIGHUP, when the firmware crashes/finishes,
 * and when the process that started it dies (it is reparented: getppid() changes), so a host
 * killed with SIGKILL never leaves an emulator running.
 *
 * Written against libsimavr's public headers only; it does not use simavr's uart_pty part
 * (which always symlinks /tmp/simavr-uart0, so parallel emulators would collide, and which
 * cannot report the pty path on stdout).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <pty.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>

static volatile sig_atomic_t stop;
static int master_fd = -1;
static int xon = 1;
static unsigned long tx_bytes, rx_bytes, tx_dropped;

static void on_signal(int sig) { (void)sig; stop = 1; }

/* Firmware wrote a byte to USART0: forward it to the pty master. */
static void uart_out_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    uint8_t c = (uint8_t)value;
    if (write(master_fd, &c, 1) == 1)
        tx_bytes++;
    else
        tx_dropped++; /* nobody reading and the pty buffer full: a real UART drops too */
}

static void xon_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)value; (void)param;
    xon = 1;
}

static void xoff_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)value; (void)param;
    xon = 0;
}

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char **argv)
{
    const char *mcu = "atmega2560", *link = NULL;
    unsigned long freq = 16000000UL;
    int realtime = 1, opt;
    while ((opt = getopt(argc, argv, "m:f:l:x")) != -1) {
        switch (opt) {
        case 'm': mcu = optarg; break;
        case 'f': freq = strtoul(optarg, NULL, 10); break;
        case 'l': link = optarg; break;
        case 'x': realtime = 0; break;
        default:
            fprintf(stderr, "usage: %s [-m mcu] [-f hz] [-l link] [-x] firmware.elf\n", argv[0]);
            return 2;
        }
    }
    if (optind >= argc) {
        fprintf(stderr, "ufsmm_emu: no firmware ELF given\n");
        return 2;
    }
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(argv[optind], &fw) != 0) {
        fprintf(stderr, "ufsmm_emu: cannot read ELF %s\n", argv[optind]);
        return 1;
    }
    avr_t *avr = avr_make_mcu_by_name(mcu);
    if (!avr) {
        fprintf(stderr, "ufsmm_emu: simavr has no core %s\n", mcu);
        return 1;
    }
    avr_init(avr);
    avr->log = LOG_ERROR;
    avr_load_firmware(avr, &fw);
    avr->frequency = (uint32_t)freq; /* the ELF may carry none */

    int slave_fd;
    char name[128];
    if (openpty(&master_fd, &slave_fd, name, NULL, NULL) != 0) {
        perror("ufsmm_emu: openpty");
        return 1;
    }
    /* Raw mode on the slave: no echo, no line discipline, 8-bit clean. We keep our own slave
     * fd open so the master never sees EIO/hang-up when a client closes and reopens. */
    struct termios tio;
    tcgetattr(slave_fd, &tio);
    cfmakeraw(&tio);
    tcsetattr(slave_fd, TCSANOW, &tio);
    fcntl(master_fd, F_SETFL, fcntl(master_fd, F_GETFL) | O_NONBLOCK);
    if (link) {
        unlink(link);
        if (symlink(name, link) != 0)
            perror("ufsmm_emu: symlink");
    }

    uint32_t f = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &f);
    f &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &f);
    avr_irq_t *in_irq = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart_out_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            xon_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                            xoff_hook, NULL);

    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    signal(SIGHUP, on_signal);
    const pid_t parent = getppid();
    signal(SIGPIPE, SIG_IGN);
    /* elf_read_firmware may have printed a line without a newline: start a fresh one. */
    printf("\nPTY %s\n", name);
    fflush(stdout);

    double t0 = now_s();
    uint8_t pending[256];
    int npend = 0, ipend = 0;
    int state = cpu_Running;
    int orphaned = 0;
    while (!stop && state != cpu_Done && state != cpu_Crashed) {
        if (getppid() != parent) { /* our parent died: nobody will ever stop us */
            orphaned = 1;
            break;
        }
        for (int i = 0; i < 2000 && state != cpu_Done && state != cpu_Crashed; i++)
            state = avr_run(avr);
        /* Host -> firmware bytes, only while the UART's receive fifo has room. */
        if (ipend >= npend) {
            ssize_t r = read(master_fd, pending, sizeof pending);
            npend = r > 0 ? (int)r : 0;
            ipend = 0;
        }
        while (xon && ipend < npend) {
            avr_raise_irq(in_irq, pending[ipend++]);
            rx_bytes++;
        }
        if (realtime) {
            double sim = (double)avr->cycle / (double)freq;
            double ahead = sim - (now_s() - t0);
            if (ahead > 0.0005) {
                struct timespec ts = {0, (long)(ahead * 1e9)};
                nanosleep(&ts, NULL);
            }
        }
    }
    double sim = (double)avr->cycle / (double)freq, wall = now_s() - t0;
    fprintf(stderr, "ufsmm_emu: exit (%s): sim %.3f s, wall %.3f s, tx %lu B (%lu dropped), rx %lu B\n",
            state == cpu_Crashed ? "firmware crashed"
            : state == cpu_Done  ? "firmware done"
            : orphaned           ? "parent process gone"
                                 : "signal",
            sim, wall, tx_bytes, tx_dropped, rx_bytes);
    if (link)
        unlink(link);
    close(master_fd);
    close(slave_fd);
    avr_terminate(avr);
    return state == cpu_Crashed ? 1 : 0;
}
