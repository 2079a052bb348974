// A dependency-free C++17 client of the vgiga REST API (POSIX sockets, plain HTTP/1.1):
// what a robot's C++ node does to get grasps, without the Python SDK.
//
//   g++ -std=c++17 -O2 -Wall -o detect client/examples/detect.cpp
//   ./detect [--server http://HOST:PORT] [--query 'max_grasps=5&seed=0'] [--timeout-ms MS]
//            [--request-id ID] TSDF
//
// TSDF: a .npy file of a (40, 40, 40) little-endian float32 array, or 256000 raw bytes of
// one. The grid is in the wire encoding of docs/api.md: value (t + 1) / 2 in [0, 1] for a
// truncated signed distance t in [-1, 1], 0 = unobserved; index [i][j][k] = voxel (x, y, z),
// k fastest (C order); voxel size 0.3 m / 40 unless the query says otherwise.
//
// The body goes out as application/octet-stream, the options as query parameters. Prints
// the response JSON (ranked grasps, positions in m in the caller's frame, orientations as
// x, y, z, w) on stdout. Exit 0 on 200; on an error answer prints the server's message
// (which names the field at fault) on stderr and exits 1; 503 is retried after its
// Retry-After, up to three times, as the service asks of clients.
#include <netdb.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <iostream>
#include <iterator>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

namespace {

constexpr std::size_t kGridBytes = 40 * 40 * 40 * sizeof(float);  // 256000

struct Url {
  std::string host, port, path;
};

Url parse_url(const std::string& url) {
  const std::string scheme = "http://";
  if (url.rfind(scheme, 0) != 0) throw std::runtime_error("--server must be http://HOST:PORT");
  std::string rest = url.substr(scheme.size());
  const auto slash = rest.find('/');
  const std::string hostport = rest.substr(0, slash);
  const auto colon = hostport.rfind(':');
  Url u;
  u.host = colon == std::string::npos ? hostport : hostport.substr(0, colon);
  u.port = colon == std::string::npos ? "80" : hostport.substr(colon + 1);
  u.path = slash == std::string::npos ? "" : rest.substr(slash);
  while (!u.path.empty() && u.path.back() == '/') u.path.pop_back();
  return u;
}

// The grid's 256000 bytes: a .npy file's data after its header, or a raw file as it is.
std::string read_grid(const std::string& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) throw std::runtime_error("cannot read " + file);
  std::string data((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (data.rfind("\x93NUMPY", 0) == 0) {
    if (data.size() < 10) throw std::runtime_error(file + ": truncated .npy header");
    const auto major = static_cast<unsigned char>(data[6]);
    std::size_t header_len, start;
    if (major == 1) {
      header_len = static_cast<unsigned char>(data[8]) |
                   (static_cast<std::size_t>(static_cast<unsigned char>(data[9])) << 8);
      start = 10;
    } else {
      if (data.size() < 12) throw std::runtime_error(file + ": truncated .npy header");
      header_len = 0;
      for (int b = 3; b >= 0; --b)
        header_len = (header_len << 8) | static_cast<unsigned char>(data[8 + b]);
      start = 12;
    }
    const std::string header = data.substr(start, header_len);
    if (header.find("'<f4'") == std::string::npos || header.find("(40, 40, 40)") == std::string::npos ||
        header.find("'fortran_order': False") == std::string::npos)
      throw std::runtime_error(file + ": not a C-order little-endian float32 (40, 40, 40) array: " +
                               header);
    data = data.substr(start + header_len);
  }
  if (data.size() != kGridBytes)
    throw std::runtime_error(file + ": " + std::to_string(data.size()) + " bytes of grid, expected " +
                             std::to_string(kGridBytes));
  return data;
}

struct Response {
  int status = 0;
  std::string headers, body;
};

std::string header_value(const std::string& headers, const std::string& name) {
  std::istringstream lines(headers);
  std::string line;
  while (std::getline(lines, line)) {
    const auto colon = line.find(':');
    if (colon == std::string::npos) continue;
    std::string key = line.substr(0, colon);
    for (auto& c : key) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    if (key == name) {
      std::string v = line.substr(colon + 1);
      v.erase(0, v.find_first_not_of(" \t"));
      v.erase(v.find_last_not_of(" \t\r") + 1);
      return v;
    }
  }
  return "";
}

// One HTTP/1.1 request on a fresh connection ("Connection: close": the body ends with it).
Response post(const Url& url, const std::string& target, const std::string& body,
              const std::vector<std::string>& extra_headers) {
  addrinfo hints{}, *found = nullptr;
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  if (const int rc = getaddrinfo(url.host.c_str(), url.port.c_str(), &hints, &found); rc != 0)
    throw std::runtime_error("cannot resolve " + url.host + ": " + gai_strerror(rc));
  int fd = -1;
  for (addrinfo* a = found; a != nullptr && fd < 0; a = a->ai_next) {
    fd = socket(a->ai_family, a->ai_socktype, a->ai_protocol);
    if (fd >= 0 && connect(fd, a->ai_addr, a->ai_addrlen) != 0) {
      close(fd);
      fd = -1;
    }
  }
  freeaddrinfo(found);
  if (fd < 0) throw std::runtime_error("cannot connect to " + url.host + ":" + url.port);
  std::ostringstream req;
  req << "POST " << target << " HTTP/1.1\r\nHost: " << url.host << ":" << url.port
      << "\r\nContent-Type: application/octet-stream\r\nContent-Length: " << body.size()
      << "\r\nConnection: close\r\n";
  for (const auto& h : extra_headers) req << h << "\r\n";
  req << "\r\n" << body;
  const std::string out = req.str();
  for (std::size_t sent = 0; sent < out.size();) {
    const ssize_t n = send(fd, out.data() + sent, out.size() - sent, 0);
    if (n <= 0) {
      close(fd);
      throw std::runtime_error("connection lost while sending");
    }
    sent += static_cast<std::size_t>(n);
  }
  std::string raw;
  char buf[65536];
  for (ssize_t n; (n = recv(fd, buf, sizeof buf, 0)) > 0;) raw.append(buf, static_cast<std::size_t>(n));
  close(fd);
  const auto end = raw.find("\r\n\r\n");
  if (raw.rfind("HTTP/1.", 0) != 0 || end == std::string::npos)
    throw std::runtime_error("not an HTTP answer from " + url.host + ":" + url.port);
  Response r;
  r.status = std::stoi(raw.substr(9, 3));
  r.headers = raw.substr(0, end);
  r.body = raw.substr(end + 4);
  if (header_value(r.headers, "transfer-encoding") == "chunked") {  // de-chunk
    std::string plain;
    for (std::size_t pos = 0;;) {
      const auto eol = r.body.find("\r\n", pos);
      if (eol == std::string::npos) break;
      const std::size_t size = std::stoul(r.body.substr(pos, eol - pos), nullptr, 16);
      if (size == 0) break;
      plain += r.body.substr(eol + 2, size);
      pos = eol + 2 + size + 2;
    }
    r.body = plain;
  }
  return r;
}

}  // namespace

int main(int argc, char** argv) {
  std::string server = "http://localhost:8000", query, file, timeout_ms, request_id;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) throw std::runtime_error(a + " needs a value");
      return argv[++i];
    };
    try {
      if (a == "--server") server = value();
      else if (a == "--query") query = value();
      else if (a == "--timeout-ms") timeout_ms = value();
      else if (a == "--request-id") request_id = value();
      else if (a.rfind("--", 0) == 0) throw std::runtime_error("unknown option " + a);
      else file = a;
    } catch (const std::exception& e) {
      std::cerr << "error: " << e.what() << "\n";
      return 2;
    }
  }
  if (file.empty()) {
    std::cerr << "usage: detect [--server URL] [--query Q] [--timeout-ms MS] [--request-id ID] TSDF\n";
    return 2;
  }
  try {
    const Url url = parse_url(server);
    const std::string grid = read_grid(file);
    const std::string target = url.path + "/detect" + (query.empty() ? "" : "?" + query);
    std::vector<std::string> headers;
    if (!timeout_ms.empty()) headers.push_back("X-Timeout-Ms: " + timeout_ms);
    if (!request_id.empty()) headers.push_back("X-Request-Id: " + request_id);
    for (int attempt = 0;; ++attempt) {
      const Response r = post(url, target, grid, headers);
      if (r.status == 200) {
        std::cout << r.body << "\n";
        return 0;
      }
      const std::string retry_after = header_value(r.headers, "retry-after");
      if (r.status == 503 && !retry_after.empty() && attempt < 3) {
        std::this_thread::sleep_for(std::chrono::seconds(std::stoi(retry_after)));
        continue;
      }
      std::cerr << "HTTP " << r.status << " (request " << header_value(r.headers, "x-request-id")
                << "): " << r.body << "\n";
      return 1;
    }
  } catch (const std::exception& e) {
    std::cerr << "error: " << e.what() << "\n";
    return 1;
  }
}
