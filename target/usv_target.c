/* usv-target: a DCP 1.0 slave over UDP/IPv4 serving one co-simulation FMU (FMI 2.0 or 3.0),
 * the stand-in for a controller on its own computer.
 *
 *   usv-target CONTROLLER.fmu --port P [--host ADDR] [--set NAME=VALUE]... [--description PATH] [--once]
 *              [--rt PRIORITY] [--cpu N]
 *
 * Prints the slave description's path, then one line per state change. The loop waits on the
 * socket, the clock (the next real-time step) and SIGINT/SIGTERM (a signalfd) only; every
 * allocation happens before the first datagram. --once: exit when the master deregisters.
 * --rt: SCHED_FIFO at PRIORITY (1-99) with all memory locked (mlockall); --cpu: pinned to CPU N.
 * Each says in a line what it got; one not permitted here is logged and the target runs on
 * without it. */
#define _GNU_SOURCE
#include <arpa/inet.h>
#include <dlfcn.h>
#include <errno.h>
#include <ftw.h>
#include <netinet/in.h>
#include <poll.h>
#include <sched.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/signalfd.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "dcp_slave.h"
#include "slave_description.h"

#define MAX_SETS 256

typedef struct {
    const char *fmu, *host, *description;
    long port;
    int once;
    long rt_priority, cpu;      /* 0 / -1: not asked for */
    const char *sets[MAX_SETS];
    int n_sets;
} options;

static void usage(const char *problem) {
    fprintf(stderr, "usv-target: %s\nusage: usv-target CONTROLLER.fmu --port P [--host ADDR] [--set NAME=VALUE]... "
                    "[--description PATH] [--once] [--rt PRIORITY] [--cpu N]\n", problem);
}

static int parse(int argc, char **argv, options *o) {
    memset(o, 0, sizeof *o);
    o->host = "127.0.0.1";
    o->port = -1;
    o->cpu = -1;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        int has_value = i + 1 < argc;
        if (!strcmp(a, "--port") && has_value) {
            char *end = NULL;
            o->port = strtol(argv[++i], &end, 10);
            if (*end || o->port < 1 || o->port > 65535) { usage("--port takes a UDP port, 1 to 65535"); return -1; }
        } else if (!strcmp(a, "--rt") && has_value) {
            char *end = NULL;
            o->rt_priority = strtol(argv[++i], &end, 10);
            if (*end || o->rt_priority < 1 || o->rt_priority > 99) {
                usage("--rt takes a SCHED_FIFO priority, 1 to 99 (e.g. --rt 50)");
                return -1;
            }
        } else if (!strcmp(a, "--cpu") && has_value) {
            char *end = NULL;
            o->cpu = strtol(argv[++i], &end, 10);
            if (*end || o->cpu < 0 || o->cpu >= CPU_SETSIZE) { usage("--cpu takes a CPU number, 0 for the first"); return -1; }
        } else if (!strcmp(a, "--host") && has_value) o->host = argv[++i];
        else if (!strcmp(a, "--description") && has_value) o->description = argv[++i];
        else if (!strcmp(a, "--set") && has_value) {
            if (o->n_sets == MAX_SETS) { usage("too many --set"); return -1; }
            if (!strchr(argv[i + 1], '=')) { usage("--set takes NAME=VALUE"); return -1; }
            o->sets[o->n_sets++] = argv[++i];
        } else if (!strcmp(a, "--once")) o->once = 1;
        else if (a[0] == '-') { usage("unknown option (or one without its value)"); return -1; }
        else if (!o->fmu) o->fmu = a;
        else { usage("one FMU only"); return -1; }
    }
    if (!o->fmu) { usage("no FMU given"); return -1; }
    if (o->port < 0) { usage("--port is required"); return -1; }
    return 0;
}

static int64_t clock_ns(clockid_t clock) {
    struct timespec ts;
    clock_gettime(clock, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

/* --rt and --cpu, each where permitted: a line says what was got, or why not (never a failure) */
static void real_time(const options *o) {
    if (o->cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET((int)o->cpu, &set);
        if (sched_setaffinity(0, sizeof set, &set) == 0) printf("real time: pinned to CPU %ld\n", o->cpu);
        else printf("real time: not pinned to CPU %ld (%s); running on any CPU\n", o->cpu, strerror(errno));
    }
    if (o->rt_priority > 0) {
        if (mlockall(MCL_CURRENT | MCL_FUTURE) == 0) printf("real time: memory locked\n");
        else printf("real time: memory not locked (mlockall: %s; needs CAP_IPC_LOCK or a larger ulimit -l)\n",
                    strerror(errno));
        struct sched_param param = {.sched_priority = (int)o->rt_priority};
        if (sched_setscheduler(0, SCHED_FIFO, &param) == 0) printf("real time: SCHED_FIFO priority %ld\n", o->rt_priority);
        else printf("real time: SCHED_FIFO not permitted (%s; needs root, CAP_SYS_NICE or an rtprio limit); "
                    "running SCHED_OTHER\n", strerror(errno));
    }
}

static int send_datagram(void *context, dcp_endpoint to, const uint8_t *pdu, size_t size) {
    int fd = *(const int *)context;
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons(to.port), .sin_addr.s_addr = htonl(to.ip)};
    if (to.port == 0) return -1; /* no master yet */
    return sendto(fd, pdu, size, 0, (struct sockaddr *)&a, sizeof a) == (ssize_t)size ? 0 : -1;
}

static int remove_entry(const char *path, const struct stat *st, int flag, struct FTW *ftw) {
    (void)st; (void)flag; (void)ftw;
    return remove(path);
}

/* what the loop watches of the slave's states: --once's end, and the allocations while running */
typedef struct {
    long (*allocations)(void); /* a counter of heap allocations the test harness may preload */
    long at_run;
    uint8_t last;
    int registered;
} watcher;

/* after every datagram and step: a session can pass through several states in one wake-up */
static void watch(watcher *w, const dcp_slave *slave) {
    if (slave->state == w->last) return;
    if (slave->state == RUNNING && w->allocations) w->at_run = w->allocations();
    if (slave->state == STOPPED && w->allocations) printf("heap allocations while running: %ld\n", w->allocations() - w->at_run);
    if (slave->state != ALIVE) w->registered = 1;
    w->last = slave->state;
}

/* serve until a signal (or, with --once, the master's STC_deregister); 0 on a clean end */
static int serve(int fd, int signals, dcp_slave *slave, int once) {
    watcher w = {(long (*)(void))dlsym(RTLD_DEFAULT, "usv_target_allocations"), 0, slave->state, 0};
    uint8_t datagram[DCP_MAX_PDU + 1];
    for (;;) {
        struct pollfd fds[2] = {{.fd = fd, .events = POLLIN}, {.fd = signals, .events = POLLIN}};
        int64_t next = dcp_slave_next_step_ns(slave), now = clock_ns(CLOCK_MONOTONIC);
        struct timespec wait = {0, 0};
        if (next > now) wait = (struct timespec){(next - now) / 1000000000LL, (next - now) % 1000000000LL};
        int ready = ppoll(fds, 2, next >= 0 ? &wait : NULL, NULL);
        if (ready < 0 && errno != EINTR) { perror("usv-target: ppoll"); return 1; }
        if (fds[1].revents & POLLIN) {
            fprintf(stderr, "usv-target: signal, exiting\n");
            return 0;
        }
        /* every datagram waiting, each followed by the steps then due: a flood cannot hold up a step */
        while (ready > 0 && (fds[0].revents & POLLIN)) {
            struct sockaddr_in from;
            socklen_t len = sizeof from;
            ssize_t n = recvfrom(fd, datagram, sizeof datagram, MSG_DONTWAIT, (struct sockaddr *)&from, &len);
            if (n < 0) break;
            dcp_endpoint sender = {ntohl(from.sin_addr.s_addr), ntohs(from.sin_port)};
            dcp_slave_receive(slave, datagram, (size_t)n, sender, clock_ns(CLOCK_MONOTONIC), clock_ns(CLOCK_REALTIME));
            watch(&w, slave);
            dcp_slave_tick(slave, clock_ns(CLOCK_MONOTONIC));
            watch(&w, slave);
            if (once && w.registered && slave->state == ALIVE) return 0;
        }
        dcp_slave_tick(slave, clock_ns(CLOCK_MONOTONIC));
        watch(&w, slave);
    }
}

int main(int argc, char **argv) {
    options o;
    if (parse(argc, argv, &o)) return 2;
    setvbuf(stdout, NULL, _IOLBF, 0);
    struct sockaddr_in address = {.sin_family = AF_INET, .sin_port = htons((uint16_t)o.port)};
    if (inet_pton(AF_INET, o.host, &address.sin_addr) != 1) {
        usage("--host takes an IPv4 address, e.g. 127.0.0.1 or 0.0.0.0");
        return 2;
    }
    const char *tmp = getenv("TMPDIR");
    char directory[4096];
    snprintf(directory, sizeof directory, "%s/usv-target-XXXXXX", tmp && *tmp ? tmp : "/tmp");
    if (!mkdtemp(directory)) { perror("usv-target: mkdtemp"); return 1; }
    int rc = 1, fd = -1, signals = -1;
    char err[1024] = "";
    fmu_model *model = calloc(1, sizeof *model);
    dcp_slave *slave = calloc(1, sizeof *slave);
    fmu_host *fmu = NULL;
    if (!model || !slave) { fprintf(stderr, "usv-target: out of memory\n"); goto done; }
    char unpacked[4200];
    snprintf(unpacked, sizeof unpacked, "%s/fmu", directory);
    fmu = fmu_host_open(o.fmu, unpacked, model, err, sizeof err);
    if (!fmu) { fprintf(stderr, "usv-target: %s\n", err); goto done; }
    fd = socket(AF_INET, SOCK_DGRAM, 0);
    if (fd < 0 || bind(fd, (struct sockaddr *)&address, sizeof address) != 0) {
        fprintf(stderr, "usv-target: cannot bind UDP %s:%ld: %s (another target on that port? pick another with --port)\n",
                o.host, o.port, strerror(errno));
        goto done;
    }
    dcp_slave_init(slave, model, fmu, (uint16_t)o.port, send_datagram, &fd);
    for (int i = 0; i < o.n_sets; i++) {
        char name[FMU_NAME_LEN];
        const char *eq = strchr(o.sets[i], '=');
        snprintf(name, sizeof name, "%.*s", (int)(eq - o.sets[i]), o.sets[i]);
        if (dcp_slave_set(slave, name, eq + 1, err, sizeof err)) { fprintf(stderr, "usv-target: %s\n", err); goto done; }
    }
    char description[4400];
    if (o.description) snprintf(description, sizeof description, "%s", o.description);
    else snprintf(description, sizeof description, "%s/%s.dcpx.xml", directory, model->identifier);
    if (slave_description_write(description, model, o.host, (uint16_t)o.port)) {
        fprintf(stderr, "usv-target: cannot write the slave description %s: %s\n", description, strerror(errno));
        goto done;
    }
    sigset_t mask;
    sigemptyset(&mask);
    sigaddset(&mask, SIGINT);
    sigaddset(&mask, SIGTERM);
    sigprocmask(SIG_BLOCK, &mask, NULL);
    signals = signalfd(-1, &mask, 0);
    if (signals < 0) { perror("usv-target: signalfd"); goto done; }
    printf("slave description: %s\n", description);
    printf("FMU %s (FMI %d.0): %zu variables served, %zu skipped; DCP slave on udp %s:%ld\n", model->identifier,
           model->fmi_version, model->n_vars, model->skipped, o.host, o.port);
    real_time(&o);
    printf("state %s\n", dcp_state_name(slave->state));
    rc = serve(fd, signals, slave, o.once);
    dcp_slave_report(slave);
done:
    if (signals >= 0) close(signals);
    if (fd >= 0) close(fd);
    fmu_host_close(fmu);
    if (model) free(model->unit_definitions);
    free(model);
    free(slave);
    nftw(directory, remove_entry, 16, FTW_DEPTH | FTW_PHYS);
    return rc;
}
