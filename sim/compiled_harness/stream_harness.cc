// The C++ harness of akcel's compiled engine (sim/compiled.py fills in the @KEYS@).
// Harness version @VERSION@; generated per component, do not edit the copy in build/.
//
// Per clock cycle: every feeder, collector and memory drives its inputs of the design,
// the design settles (eval), the values a clock edge sees are sampled, the clock rises,
// then the feeders, collectors and memories update their state from what they sampled.
// This is the order of sim/streams.py's testbenches and sim/memory.py's MemoryModel.
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <vector>
#include "V@TOP@.h"
#include "verilated.h"
@TRACE_INCLUDE@

static FILE *fin, *fout;
static void rd(void *p, size_t n) {
    if (n && fread(p, 1, n, fin) != n) { fprintf(stderr, "akcel harness: short input\n"); exit(3); }
}
static void wr(const void *p, size_t n) { if (n) fwrite(p, 1, n, fout); }
static uint64_t rd64() { uint64_t v; rd(&v, 8); return v; }
static double rdf64() { double v; rd(&v, 8); return v; }
static uint8_t rd8() { uint8_t v; rd(&v, 1); return v; }

// bits [off, off+n) of a little-endian array of 32-bit words, n <= 64
static uint64_t get_bits(const uint32_t *w, int off, int n) {
    uint64_t v = 0;
    for (int got = 0; got < n;) {
        int word = (off + got) >> 5, bit = (off + got) & 31, take = 32 - bit;
        if (take > n - got) take = n - got;
        uint64_t part = (w[word] >> bit) & (take == 32 ? 0xFFFFFFFFull : ((1ull << take) - 1));
        v |= part << got;
        got += take;
    }
    return v;
}

// Python's random.Random: MT19937 seeded by init_by_array, random(), randint()
struct PyRandom {
    uint32_t mt[624]; int mti = 625;
    void init_genrand(uint32_t s) {
        mt[0] = s;
        for (mti = 1; mti < 624; mti++)
            mt[mti] = 1812433253u * (mt[mti - 1] ^ (mt[mti - 1] >> 30)) + (uint32_t)mti;
    }
    void seed(const std::vector<uint32_t> &key) {
        init_genrand(19650218u);
        int i = 1, j = 0, n = (int)key.size();
        for (int k = (624 > n ? 624 : n); k; k--) {
            mt[i] = (mt[i] ^ ((mt[i - 1] ^ (mt[i - 1] >> 30)) * 1664525u)) + key[j] + (uint32_t)j;
            i++; j++;
            if (i >= 624) { mt[0] = mt[623]; i = 1; }
            if (j >= n) j = 0;
        }
        for (int k = 623; k; k--) {
            mt[i] = (mt[i] ^ ((mt[i - 1] ^ (mt[i - 1] >> 30)) * 1566083941u)) - (uint32_t)i;
            i++;
            if (i >= 624) { mt[0] = mt[623]; i = 1; }
        }
        mt[0] = 0x80000000u;
        mti = 624;
    }
    uint32_t next() {
        static const uint32_t mag01[2] = {0u, 0x9908b0dfu};
        uint32_t y;
        if (mti >= 624) {
            int kk;
            for (kk = 0; kk < 624 - 397; kk++) {
                y = (mt[kk] & 0x80000000u) | (mt[kk + 1] & 0x7fffffffu);
                mt[kk] = mt[kk + 397] ^ (y >> 1) ^ mag01[y & 1u];
            }
            for (; kk < 623; kk++) {
                y = (mt[kk] & 0x80000000u) | (mt[kk + 1] & 0x7fffffffu);
                mt[kk] = mt[kk + (397 - 624)] ^ (y >> 1) ^ mag01[y & 1u];
            }
            y = (mt[623] & 0x80000000u) | (mt[0] & 0x7fffffffu);
            mt[623] = mt[396] ^ (y >> 1) ^ mag01[y & 1u];
            mti = 0;
        }
        y = mt[mti++];
        y ^= (y >> 11); y ^= (y << 7) & 0x9d2c5680u; y ^= (y << 15) & 0xefc60000u; y ^= (y >> 18);
        return y;
    }
    double random() {
        uint32_t a = next() >> 5, b = next() >> 6;
        return (a * 67108864.0 + b) * (1.0 / 9007199254740992.0);
    }
    uint64_t below(uint64_t n) {  // _randbelow_with_getrandbits, n < 2**32
        int k = 0;
        while ((n >> k) != 0) k++;
        uint64_t r = next() >> (32 - k);
        while (r >= n) r = next() >> (32 - k);
        return r;
    }
    int64_t randint(int64_t lo, int64_t hi) { return lo + (int64_t)below((uint64_t)(hi - lo + 1)); }
};

struct Feeder {
    int words; uint64_t n = 0, k = 0; uint32_t gap = 0; bool gaps = false, done = false;
    std::vector<uint32_t> data, gap_list; std::vector<uint64_t> cyc;
    void load() {
        n = rd64(); data.resize(n * words); rd(data.data(), data.size() * 4);
        gaps = rd8();
        if (gaps) { gap_list.resize(n); rd(gap_list.data(), n * 4); }
        cyc.reserve(n); k = 0; gap = (n && gaps) ? gap_list[0] : 0; done = (n == 0);
    }
    bool valid() const { return !done && gap == 0; }
    const uint32_t *item() const { return &data[(k < n ? k : 0) * words]; }
};

struct Collector {
    int words; uint64_t expect = 0, got = 0, idle = 0, nbits = 0; bool pattern = false;
    bool done = false, active = false;
    uint8_t ready = 1; std::vector<uint8_t> bits; std::vector<uint32_t> data;
    std::vector<uint64_t> cyc;
    void load() {
        active = rd8(); expect = rd64(); pattern = rd8();
        if (pattern) { nbits = rd64(); bits.resize((nbits + 7) / 8); rd(bits.data(), bits.size()); }
        data.reserve((expect + 64) * words); cyc.reserve(expect + 64);
        done = !active;
        if (!active) ready = 0;  // an output nobody collects: never ready
    }
    uint8_t ready_at(uint64_t c) const {
        if (!pattern || c >= nbits) return 1;
        return (bits[c >> 3] >> (c & 7)) & 1;
    }
};

// sim/memory.py's MemoryModel, cycle for cycle (same random draws, same token bucket)
struct Memory {
    int aw, dw, dwords;  // address bits, data bits, 32-bit words per data word
    bool active = false;
    uint64_t words = 0, lat_lo = 1, lat_hi = 1, max_out = 64, cycle = 0, last_time = 0;
    double rate = 2.0, stall_prob = 0.0, cap = 2.0, tokens = 2.0;
    PyRandom rng; std::vector<uint32_t> store;
    std::deque<std::pair<uint64_t, std::vector<uint32_t>>> pending;
    bool last_rv = false, last_wv = false, prefer_read = true;
    bool stalled = false, rd_ok = false, wr_ok = false, head = false;
    uint64_t cnt[9] = {0};  // reads writes bytes_read bytes_written read_wait write_wait
                            // response_wait stall cycles
    void load() {
        active = rd8();
        if (!active) return;
        words = rd64(); lat_lo = rd64(); lat_hi = rd64(); rate = rdf64(); stall_prob = rdf64();
        max_out = rd64();
        uint64_t nkey = rd64(); std::vector<uint32_t> key(nkey);
        rd(key.data(), nkey * 4);
        rng.seed(key);
        cap = rate > 1.0 ? rate : 1.0; tokens = cap;
        store.assign(words * dwords, 0);
        if (rd8()) rd(store.data(), store.size() * 4);
    }
    void begin_cycle() {
        if (!active) { rd_ok = wr_ok = head = false; return; }
        stalled = stall_prob > 0.0 && rng.random() < stall_prob;
        if (cycle) tokens = std::fmin(cap, tokens + rate);
        rd_ok = wr_ok = false;
        if (!stalled) {
            int n = (int)(tokens + 1e-9);
            if (n >= 2) { rd_ok = wr_ok = true; }
            else if (n == 1) {
                if (last_rv && last_wv) { rd_ok = prefer_read; wr_ok = !prefer_read; prefer_read = !prefer_read; }
                else if (last_wv) wr_ok = true;
                else rd_ok = true;
            }
            rd_ok = rd_ok && pending.size() < max_out;
        } else {
            cnt[7]++;
        }
        head = !pending.empty() && pending.front().first <= cycle && !stalled;
    }
    const uint32_t *head_data() const { return pending.front().second.data(); }
    void end_cycle(bool rv, const uint32_t *raddr, bool wv, const uint32_t *wpay, bool rsr) {
        if (!active) return;
        cnt[8]++;
        last_rv = rv; last_wv = wv;
        if (wv) {
            if (wr_ok) {
                uint64_t addr = get_bits(wpay, 0, aw);
                check(addr, "write");
                int nbytes = dw / 8;
                uint32_t *dst = &store[addr * dwords];
                int nmask = 0;
                for (int b = 0; b < nbytes; b++) {
                    if (!((get_bits(wpay, aw + dw + b, 1)) & 1)) continue;
                    nmask++;
                    uint32_t byte = (uint32_t)get_bits(wpay, aw + 8 * b, 8);
                    uint32_t &word = dst[b >> 2];
                    int sh = 8 * (b & 3);
                    word = (word & ~(0xFFu << sh)) | (byte << sh);
                }
                cnt[1]++; cnt[3] += nmask; tokens -= 1;
            } else {
                cnt[5]++;
            }
        }
        if (rv) {
            if (rd_ok) {
                uint64_t addr = get_bits(raddr, 0, aw);
                check(addr, "read");
                uint64_t lat = lat_lo == lat_hi ? lat_lo : (uint64_t)rng.randint(lat_lo, lat_hi);
                if (cycle + lat > last_time) last_time = cycle + lat;
                pending.emplace_back(last_time, std::vector<uint32_t>(
                    store.begin() + addr * dwords, store.begin() + (addr + 1) * dwords));
                cnt[0]++; cnt[2] += dw / 8; tokens -= 1;
            } else {
                cnt[4]++;
            }
        }
        if (head) {
            if (rsr) pending.pop_front(); else cnt[6]++;
        }
        cycle++;
    }
    void check(uint64_t addr, const char *what) {
        if (addr >= words) {
            fprintf(stderr, "MemoryAccessError: %s of word %llu: the memory holds words 0..%llu\n",
                    what, (unsigned long long)addr, (unsigned long long)(words - 1));
            exit(4);
        }
    }
};

int main(int argc, char **argv) {
    // a tracing build also takes: WAVE START END (dump cycles START <= c < END to WAVE)
    if (argc != 3 && argc != 6) { fprintf(stderr, "usage: %s IN OUT [WAVE START END]\n", argv[0]); return 2; }
    fin = fopen(argv[1], "rb"); if (!fin) { perror(argv[1]); return 2; }
    if (rd64() != @MAGIC_IN@ull) { fprintf(stderr, "akcel harness: bad input file\n"); return 2; }
    const uint64_t max_cycles = rd64(), drain = rd64(), hard_stop = rd64();
    VerilatedContext ctx;
@TRACE_CONTEXT@
    V@TOP@ *top = new V@TOP@(&ctx);
@TRACE_OPEN@
    uint32_t cfg[@CFG_WORDS@ + 1];
    Feeder fe[@N_IN@ + 1]; Collector co[@N_OUT@ + 1]; Memory me[@N_MEM@ + 1];
@LOAD@
    // wait_for: after the streams are done, run until these outputs hold these values
    const uint64_t n_wait = rd64();
    std::vector<uint64_t> wait_idx(n_wait), wait_val(n_wait);
    for (uint64_t k = 0; k < n_wait; k++) { wait_idx[k] = rd64(); wait_val[k] = rd64(); }
    // progress: every ~interval seconds of wall time a stderr line
    // "akcel-progress CYCLE V0 V1 ..." with the values of these status outputs; the clock
    // is read only every 4096 cycles so that a run with reporting is as fast as one without
    const uint64_t n_prog = rd64();
    std::vector<uint64_t> prog_idx(n_prog);
    for (uint64_t k = 0; k < n_prog; k++) prog_idx[k] = rd64();
    const bool progress = rd8();
    const double prog_interval = rdf64();
    fclose(fin);
    auto status_value = [&](uint64_t k) -> uint64_t {
        uint64_t v = 0;
        switch (k) {
@WAIT_CASES@
        }
        return v;
    };
    typedef std::chrono::steady_clock Clock;
    Clock::time_point prog_next = Clock::now() + std::chrono::duration_cast<Clock::duration>(
        std::chrono::duration<double>(prog_interval));
@SET_CONFIG@
@CLK_LOW@
    uint64_t cycle = 0;
    bool timed_out = false;
    uint32_t obs[@OBS_WORDS@ + 1];
    for (;;) {
        bool all_done = true;
        for (int j = 0; j < @N_IN@; j++) all_done &= fe[j].done;
        for (int j = 0; j < @N_OUT@; j++) all_done &= co[j].done;
        if (all_done && n_wait) {
            top->eval();
            for (uint64_t k = 0; k < n_wait && all_done; k++) {
                uint64_t v = 0;
                switch (wait_idx[k]) {
@WAIT_CASES@
                }
                all_done = (v == wait_val[k]);
            }
        }
        if (all_done) break;
        if (cycle > hard_stop) { timed_out = true; break; }
        for (int j = 0; j < @N_OUT@; j++) if (!co[j].done) co[j].ready = co[j].ready_at(cycle);
        for (int j = 0; j < @N_MEM@; j++) me[j].begin_cycle();
@DRIVE@
        top->eval();
@TRACE_DUMP@
        bool in_fire[@N_IN@ + 1]; bool out_fire[@N_OUT@ + 1];
@SAMPLE@
@EDGE@
        cycle++;
        if (progress && (cycle & 4095) == 0 && Clock::now() >= prog_next) {
            prog_next = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                std::chrono::duration<double>(prog_interval));
            fprintf(stderr, "akcel-progress %llu", (unsigned long long)cycle);
            for (uint64_t k = 0; k < n_prog; k++)
                fprintf(stderr, " %llu", (unsigned long long)status_value(prog_idx[k]));
            fputc('\n', stderr);
            fflush(stderr);
        }
        for (int j = 0; j < @N_IN@; j++) {
            Feeder &f = fe[j];
            if (f.done) continue;
            if (in_fire[j]) {
                f.cyc.push_back(cycle); f.k++;
                if (f.k == f.n) f.done = true; else f.gap = f.gaps ? f.gap_list[f.k] : 0;
            } else if (f.gap) {
                f.gap--;
            }
        }
        for (int j = 0; j < @N_OUT@; j++) {
            Collector &c = co[j];
            if (c.done) continue;
            if (out_fire[j]) c.cyc.push_back(cycle);
            if (c.got >= c.expect && ++c.idle > drain) c.done = true;
            if (cycle > max_cycles) c.done = true;
        }
    }
@TRACE_CLOSE@
    fout = fopen(argv[2], "wb"); if (!fout) { perror(argv[2]); return 2; }
    uint64_t hdr[3] = {@MAGIC_OUT@ull, cycle, timed_out ? 1ull : 0ull};
    wr(hdr, sizeof hdr);
    for (int j = 0; j < @N_IN@; j++) { wr(&fe[j].k, 8); wr(fe[j].cyc.data(), fe[j].k * 8); }
    for (int j = 0; j < @N_OUT@; j++) {
        wr(&co[j].got, 8); wr(co[j].data.data(), co[j].got * co[j].words * 4);
        wr(co[j].cyc.data(), co[j].got * 8);
    }
    for (int j = 0; j < @N_MEM@; j++) {
        if (!me[j].active) continue;
        wr(me[j].cnt, sizeof me[j].cnt);
        wr(me[j].store.data(), me[j].store.size() * 4);
    }
@OBSERVE@
    fclose(fout);
    top->final();
    delete top;
    return 0;
}
