// A DCPLib master (DCP 1.0) for the interoperability test of usv-target:
//
//   dcplib_master nrt|srt SLAVE_DESCRIPTION.xml MASTER_PORT INPUTS.csv OUTPUTS.csv STEPS OUTPUT_NAME...
//
// Reads the slave description with DCPLib's reader (which validates it against the DCP schema),
// registers the slave, configures data id 1 (the description's inputs, in order, as float64,
// to the slave's control port) and data id 2 (the named outputs, to this master), runs through
// configuration and initialisation (STC_initialize, STC_send_outputs: the initial outputs), then
// steps once per row of INPUTS.csv (one column per input, no header): DAT_input_output,
// STC_do_step(STEPS), STC_send_outputs. Writes the initial outputs and then each step's as rows of
// OUTPUTS.csv (%.17g), stops, deregisters; exit 0, or 1 on a NACK or a time-out.
// srt: soft real time, the slave stepping every STEPS ms on its own clock from the second STC_run;
// row k of INPUTS.csv is sent after the k-th output (the first before the run), and the session
// stops after as many outputs as rows; each output row ends with its arrival time (s).
#include <iostream>  // before DCPLib's headers, which use std::cout without it

#include <dcp/driver/ethernet/udp/UdpDriver.hpp>
#include <dcp/helper/Helper.hpp>
#include <dcp/logic/DcpManagerMaster.hpp>
#include <dcp/xml/DcpSlaveDescriptionReader.hpp>

#include <arpa/inet.h>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <mutex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

namespace {

const uint8_t SLAVE = 1;
const uint16_t IN_ID = 1, OUT_ID = 2;

struct Output {
    uint64_t vr;
    bool is_float;  // else Int32
};

class Session {
public:
    Session(bool realtime, std::shared_ptr<SlaveDescription_t> description, uint16_t port,
            std::vector<std::vector<double>> inputs, std::vector<Output> outputs, std::vector<uint64_t> input_vrs,
            uint32_t steps)
        : realtime(realtime), description(description), driver("127.0.0.1", port), port(port), inputs(inputs),
          outputs(outputs), input_vrs(input_vrs), steps(steps) {
        manager = new DcpManagerMaster(driver.getDcpDriver());
        const auto &control = description->TransportProtocols.UDP_IPv4->Control;
        slave_port = *control->port;
        slave_ip = ntohl(inet_addr(control->host->c_str()));
        uint8_t info[6];
        std::memcpy(info, &slave_port, 2);
        std::memcpy(info + 2, &slave_ip, 4);
        driver.getDcpDriver().setSlaveNetworkInformation(SLAVE, info);
        driver.getDcpDriver().setTargetNetworkInformation(IN_ID, info);  // where our DAT_input_output go
        manager->setAckReceivedListener<SYNC>([this](uint8_t, uint16_t) { acked(); });
        manager->setNAckReceivedListener<SYNC>([this](uint8_t, uint16_t seq, DcpError error) {
            fail("RSP_nack to seq " + std::to_string(seq) + ": error " + std::to_string((int)error));
        });
        manager->setStateChangedNotificationReceivedListener<SYNC>(
            [this](uint8_t, DcpState state) { changed(state); });
        manager->setDataReceivedListener<SYNC>([this](uint16_t id, size_t size, uint8_t *payload) {
            received(id, size, payload);
        });
    }

    int run(const char *out_path) {
        std::thread io(&DcpManagerMaster::start, manager);
        std::this_thread::sleep_for(std::chrono::milliseconds(200));
        manager->STC_register(SLAVE, DcpState::ALIVE, convertToUUID(description->uuid),
                              realtime ? DcpOpMode::SRT : DcpOpMode::NRT, 1, 0);
        std::unique_lock<std::mutex> lock(mutex);
        bool finished = done.wait_for(lock, std::chrono::seconds(120), [this] { return over; });
        lock.unlock();
        if (!finished) fail("no end of the session in 120 s (last state " + std::to_string((int)last) + ")");
        std::ofstream out(out_path);
        out.precision(17);
        for (const auto &row : rows) {
            for (size_t i = 0; i < row.size(); i++) out << (i ? "," : "") << row[i];
            out << "\n";
        }
        out.close();
        std::cout << "dcplib master: " << (rows.empty() ? 0 : rows.size() - 1) << " steps, outputs in " << out_path << std::endl;
        std::fflush(stdout);
        std::_Exit(ok ? 0 : 1);  // DCPLib's io thread has no clean stop
    }

private:
    void fail(const std::string &why) {
        std::cerr << "dcplib master: " << why << std::endl;
        ok = false;
        finish();
    }

    void finish() {
        std::lock_guard<std::mutex> lock(mutex);
        over = true;
        done.notify_all();
    }

    void acked() {
        if (--pending_acks == 0) manager->STC_prepare(SLAVE, DcpState::CONFIGURATION);
    }

    void configure() {
        manager->CFG_time_res(SLAVE, 1, 1000);
        for (size_t i = 0; i < input_vrs.size(); i++)
            manager->CFG_input(SLAVE, IN_ID, (uint16_t)i, input_vrs[i], DcpDataType::float64);
        for (size_t i = 0; i < outputs.size(); i++) manager->CFG_output(SLAVE, OUT_ID, (uint16_t)i, outputs[i].vr);
        manager->CFG_steps(SLAVE, OUT_ID, steps);
        manager->CFG_source_network_information_UDP(SLAVE, IN_ID, slave_ip, slave_port);
        manager->CFG_target_network_information_UDP(SLAVE, OUT_ID, 0x7F000001, port);
        pending_acks = (int)(3 + input_vrs.size() + outputs.size() + 1);
    }

    void send_inputs(const std::vector<double> &row) {
        std::vector<uint8_t> payload(8 * row.size());
        std::memcpy(payload.data(), row.data(), payload.size());  // float64, little endian
        manager->DAT_input_output(IN_ID, payload.data(), payload.size());
    }

    void step() {
        send_inputs(inputs[k]);
        manager->STC_do_step(SLAVE, DcpState::RUNNING, steps);
    }

    void changed(DcpState state) {
        last = state;
        switch (state) {
        case DcpState::CONFIGURATION: configure(); break;
        case DcpState::PREPARED: manager->STC_configure(SLAVE, DcpState::PREPARED); break;
        case DcpState::CONFIGURED:
            if (!initialized) manager->STC_initialize(SLAVE, DcpState::CONFIGURED);
            else manager->STC_run(SLAVE, DcpState::CONFIGURED, 0);
            initialized = true;
            break;
        case DcpState::INITIALIZED: manager->STC_send_outputs(SLAVE, DcpState::INITIALIZED); break;
        case DcpState::SYNCHRONIZED:
            if (realtime) send_inputs(inputs[0]);
            manager->STC_run(SLAVE, DcpState::SYNCHRONIZED, 0);
            break;
        case DcpState::RUNNING:
            if (realtime) break;  // the slave steps on its own clock
            if (k < inputs.size()) step();
            else manager->STC_stop(SLAVE, DcpState::RUNNING);
            break;
        case DcpState::COMPUTED: manager->STC_send_outputs(SLAVE, DcpState::COMPUTED); break;
        case DcpState::STOPPED: manager->STC_deregister(SLAVE, DcpState::STOPPED); break;
        case DcpState::ALIVE: finish(); break;
        case DcpState::ERROR_HANDLING: case DcpState::ERROR_RESOLVED: fail("the slave went to error handling"); break;
        default: break;
        }
    }

    void received(uint16_t id, size_t size, uint8_t *payload) {
        if (id != OUT_ID) return fail("DAT_input_output of data id " + std::to_string(id));
        std::vector<double> row;
        size_t at = 0;
        for (const auto &o : outputs) {
            if (o.is_float) {
                double x;
                if (at + 8 > size) return fail("output payload short");
                std::memcpy(&x, payload + at, 8);
                row.push_back(x);
                at += 8;
            } else {
                int32_t x;
                if (at + 4 > size) return fail("output payload short");
                std::memcpy(&x, payload + at, 4);
                row.push_back(x);
                at += 4;
            }
        }
        if (at != size) return fail("output payload longer than the outputs configured");
        if (rows.empty() && last != DcpState::SENDING_I) return fail("no initial outputs before the first step");
        if (realtime) {
            if (last == DcpState::SENDING_I) row.push_back(0.0);
            else row.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count());
        }
        if (last != DcpState::SENDING_I) k++;
        if (k > inputs.size()) return;  // (real time: outputs until the stop arrives)
        rows.push_back(row);
        if (realtime && last != DcpState::SENDING_I) {
            if (k < inputs.size()) send_inputs(inputs[k]);
            else manager->STC_stop(SLAVE, DcpState::RUNNING);
        }
    }

    bool realtime;
    std::shared_ptr<SlaveDescription_t> description;
    UdpDriver driver;
    DcpManagerMaster *manager;
    uint16_t port, slave_port = 0;
    uint32_t slave_ip = 0;
    std::vector<std::vector<double>> inputs;
    std::vector<Output> outputs;
    std::vector<uint64_t> input_vrs;
    uint32_t steps;
    size_t k = 0;
    int pending_acks = -1;
    std::vector<std::vector<double>> rows;
    std::mutex mutex;
    std::condition_variable done;
    bool over = false, ok = true, initialized = false;
    DcpState last = DcpState::ALIVE;
};

}  // namespace

int main(int argc, char *argv[]) {
    if (argc < 8 || (std::string(argv[1]) != "nrt" && std::string(argv[1]) != "srt")) {
        std::cerr << "usage: dcplib_master nrt|srt SLAVE_DESCRIPTION.xml MASTER_PORT INPUTS.csv OUTPUTS.csv STEPS "
                     "OUTPUT_NAME..." << std::endl;
        return 2;
    }
    const bool realtime = std::string(argv[1]) == "srt";
    argv++;
    argc--;
    std::shared_ptr<SlaveDescription_t> description = readSlaveDescription(argv[1]);
    if (!description) {
        std::cerr << "dcplib master: DCPLib cannot read the slave description " << argv[1] << std::endl;
        return 1;
    }
    std::vector<uint64_t> input_vrs;
    std::vector<Output> outputs;
    for (int i = 6; i < argc; i++) {
        bool found = false;
        for (const auto &v : description->Variables) {
            if (v.name == argv[i] && v.Output) {
                outputs.push_back({v.valueReference, v.Output->Float64 != nullptr});
                found = true;
            }
        }
        if (!found) {
            std::cerr << "dcplib master: the slave description has no output " << argv[i] << std::endl;
            return 1;
        }
    }
    for (const auto &v : description->Variables)
        if (v.Input) input_vrs.push_back(v.valueReference);
    std::cout << "dcplib master: slave " << description->dcpSlaveName << " (" << description->uuid << "), "
              << input_vrs.size() << " inputs, " << description->Variables.size() << " variables" << std::endl;
    std::vector<std::vector<double>> inputs;
    std::ifstream in(argv[3]);
    for (std::string line; std::getline(in, line);) {
        std::vector<double> row;
        std::stringstream cells(line);
        for (std::string cell; std::getline(cells, cell, ',');) row.push_back(std::stod(cell));
        if (row.size() != input_vrs.size()) {
            std::cerr << "dcplib master: an input row of " << row.size() << " values for " << input_vrs.size()
                      << " inputs" << std::endl;
            return 1;
        }
        inputs.push_back(row);
    }
    Session session(realtime, description, (uint16_t)std::stoi(argv[2]), inputs, outputs, input_vrs,
                    (uint32_t)std::stoul(argv[5]));
    return session.run(argv[4]);
}
