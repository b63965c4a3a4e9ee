# A DCPLib master for the interoperability test of usv-target (tests/test_target_dcplib.py).
# Configure with -DCMAKE_PREFIX_PATH=<DCPLib install prefix>; DCPLib is header-only.
cmake_minimum_required(VERSION 3.18)
project(usv_target_dcplib_master CXX)
set(CMAKE_CXX_STANDARD 11)

find_package(Threads REQUIRED)
find_package(XercesC REQUIRED)
# DCPLib::Ethernet links ASIO::ASIO: Debian's standalone asio (libasio-dev), headers only
if(NOT TARGET ASIO::ASIO)
    find_path(ASIO_INCLUDE_DIR asio.hpp REQUIRED)
    add_library(ASIO::ASIO INTERFACE IMPORTED)
    set_target_properties(ASIO::ASIO PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${ASIO_INCLUDE_DIR}"
                                                INTERFACE_COMPILE_DEFINITIONS ASIO_STANDALONE)
endif()
find_package(DCPLib REQUIRED)

add_executable(dcplib_master master.cpp)
target_link_libraries(dcplib_master DCPLib::Ethernet DCPLib::Master DCPLib::Xml)
